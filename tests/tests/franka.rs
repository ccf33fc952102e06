//! `jservo-plant franka`'s protocol against the franka-sim peer (the FCI protocol on MuJoCo,
//! from PyPI, installed by `tests/peers/franka-sim/setup.sh`): each test runs its own server
//! on loopback.

use std::net::{Ipv4Addr, UdpSocket};
use std::path::Path;
use std::time::Duration;

use jservo_franka::session::{Session, SessionError};
use jservo_franka::wire::{self, RobotMode, STATE_LEN};
use jservo_model::chain::ChainModel;
use jservo_model::Kinematics;
use jservo_tests::franka_sim::FrankaSim;
use jservo_tests::robot_file;

const TIMEOUT: Duration = Duration::from_secs(30);

/// Reads state datagrams until one decodes; returns it.
fn next_state(udp: &UdpSocket) -> wire::RobotState {
    let mut buf = [0u8; STATE_LEN + 1];
    let n = udp
        .recv(&mut buf)
        .expect("a robot state within the timeout");
    wire::decode_state(&buf[..n]).expect("a robot state datagram")
}

#[test]
fn the_session_connects_and_the_state_is_the_arm_the_model_describes() {
    let sim = FrankaSim::start(&[]);
    let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    udp.set_read_timeout(Some(TIMEOUT)).unwrap();
    let port = udp.local_addr().unwrap().port();
    let mut s = Session::connect(sim.addr(), port, TIMEOUT)
        .unwrap_or_else(|e| panic!("{e}\n{}", sim.log()));
    s.set_collision_behavior(&wire::CollisionThresholds::default())
        .unwrap();
    let first = next_state(&udp);
    let mut later = next_state(&udp);
    for _ in 0..20 {
        later = next_state(&udp);
    }
    assert!(
        later.message_id > first.message_id,
        "{first:?} then {later:?}"
    );
    assert_eq!(later.robot_mode, RobotMode::Idle, "{later:?}");
    assert!(later.errors.is_empty(), "{}", later.errors);
    // O_T_EE is the arm's pose at link 7 (franka-sim's end effector): the shipped FR3 chain,
    // cut at link 7, puts it at the same place for the joints the state reports.
    let chain = jservo_urdf::chain_from_file(Path::new(&robot_file("fr3.urdf")), None, "fr3_link7")
        .unwrap();
    let arm = ChainModel::<7>::new(chain, "fr3").unwrap();
    let q = nalgebra::SVector::<f64, 7>::from_column_slice(&later.q);
    let tip = arm.forward(&q);
    let reported = nalgebra::Vector3::new(later.o_t_ee[12], later.o_t_ee[13], later.o_t_ee[14]);
    // Both from the same joints; the state's numbers are f32 (about 1e-7 relative).
    assert!(
        (tip - reported).norm() < 1e-5,
        "model {tip} vs robot {reported} at q {q}"
    );
    for (i, l) in arm.limits().iter().enumerate() {
        assert!(q[i] >= l.lower && q[i] <= l.upper, "joint {i} at {}", q[i]);
    }
}

#[test]
fn a_server_of_another_version_is_refused_by_name() {
    let sim = FrankaSim::start(&["--answer-version", "5"]);
    let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let port = udp.local_addr().unwrap().port();
    let e = Session::connect(sim.addr(), port, TIMEOUT).unwrap_err();
    assert!(matches!(e, SessionError::Version { server: 5 }), "{e:?}");
    let said = e.to_string();
    assert!(
        said.contains("FCI version 5") && said.contains("version 10 only"),
        "{said}"
    );
}
