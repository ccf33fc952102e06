//! x
use anyhow::Result;
pub fn step(_a: &crate::cli::BenchStepArgs) -> Result<u8> {
    todo!()
}
