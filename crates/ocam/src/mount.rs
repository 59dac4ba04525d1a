//! Camera mounts: rotations `R_grid<-cam` from the toolbox camera frame (x = image down,
//! y = image right, z = x × y, front rays z < 0) to the grid frame (X forward, Y left, Z up).

use glam::{DMat3, DVec3};

/// A lens looking up (optical axis = grid +Z) with the top of the image facing forward:
/// toolbox x (image down) = grid -X, y (image right) = grid +Y, z = grid -Z.
pub fn mount_up() -> DMat3 {
    DMat3::from_cols(-DVec3::X, DVec3::Y, -DVec3::Z)
}

/// A lens looking forward (optical axis = grid +X) with the top of the image up:
/// toolbox x (image down) = grid -Z, y (image right) = grid -Y (right), z = grid -X.
pub fn mount_forward() -> DMat3 {
    DMat3::from_cols(-DVec3::Z, -DVec3::Y, -DVec3::X)
}

/// `Rz(yaw) Ry(pitch) Rx(roll)` (radians, grid frame, right-handed: yaw turns X towards Y,
/// i.e. to the left), to put on top of a mount: `R_grid<-cam = ypr * mount`.
pub fn ypr_rotation(yaw: f64, pitch: f64, roll: f64) -> DMat3 {
    DMat3::from_rotation_z(yaw) * DMat3::from_rotation_y(pitch) * DMat3::from_rotation_x(roll)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mounts_are_rotations_with_the_documented_axes() {
        for m in [mount_up(), mount_forward()] {
            assert!((m.determinant() - 1.0).abs() < 1e-15);
            assert!((m * m.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-15));
        }
        // Front of the lens is toolbox -z.
        assert_eq!(mount_up() * -DVec3::Z, DVec3::Z);
        assert_eq!(mount_forward() * -DVec3::Z, DVec3::X);
        // Image top (toolbox -x) is forward for the up mount, up for the forward mount.
        assert_eq!(mount_up() * -DVec3::X, DVec3::X);
        assert_eq!(mount_forward() * -DVec3::X, DVec3::Z);
        // Yaw of +90 deg turns forward into left.
        assert!(
            (ypr_rotation(core::f64::consts::FRAC_PI_2, 0.0, 0.0) * DVec3::X - DVec3::Y).length()
                < 1e-15
        );
    }
}
