//! Every integration test, in one test binary: the real programs, run as a user would. One
//! binary links the workspace once (seventeen did it seventeen times) and its harness runs the
//! tests of every file side by side, so one slow file no longer keeps a core idle.
//!
//! Each module is one file beside this one; run one of them with
//! `cargo test -p jservo-tests --test integration -- franka::`.

// The counting allocator the binaries install (zero_alloc_core counts the core's steps with
// it). It counts only on threads that armed it, so the other tests never disturb a count.
#[global_allocator]
static GLOBAL: jservo_wire::alloc_count::CountingAlloc = jservo_wire::alloc_count::CountingAlloc;

mod architecture;
mod bad_input;
mod benches;
mod corruption;
mod franka;
mod lying_plant;
mod operator;
mod output;
mod paper;
mod plot;
mod pose;
mod python;
mod realtime;
mod recording;
mod robots;
mod ros2;
mod security;
mod sensors;
mod zero_alloc_core;
