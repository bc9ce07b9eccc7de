//! The appliance's iiwa model (Denavit-Hartenberg) and the robot simulator's (product of
//! exponentials from the URDF's zero posture) are written apart; they must agree on every posture,
//! or the simulated cut would not be the cut the appliance commanded.

use kerf_appliance::core::kinematics::{Arm, JOINTS, POSITION_LIMIT_DEG};
use kerf_sim::robot::kinematics::flange;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn the_appliance_and_the_simulator_agree_on_the_flange_pose_everywhere() {
    let arm = Arm::new(Isometry3::identity(), [0.0; 7]);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut worst = (0.0f64, 0.0f64);
    for _ in 0..10_000 {
        let mut q = [0.0; JOINTS];
        for (k, a) in q.iter_mut().enumerate() {
            let l = POSITION_LIMIT_DEG[k].to_radians();
            *a = rng.random_range(-l..=l);
        }
        let (a, b) = (arm.flange(&q), flange(&q));
        let mm = (a.translation.vector - b.translation.vector).norm();
        let deg = a.rotation.angle_to(&b.rotation).to_degrees();
        worst = (worst.0.max(mm), worst.1.max(deg));
    }
    assert!(
        worst.0 < 1e-9 && worst.1 < 1e-9,
        "models differ by {} mm, {} deg",
        worst.0,
        worst.1
    );
}
