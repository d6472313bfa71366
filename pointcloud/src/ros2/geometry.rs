//! `geometry_msgs/msg/PoseArray` of grasp poses and `tf2_msgs/msg/TFMessage` of the camera's frame.
//!
//! A grasp pose sits at an instance's centroid; its x axis is the approach direction, into the item against
//! its surface normal (the normal faces the camera), and its y axis the item's longest axis made
//! perpendicular to the approach, so that a two-finger gripper closing along z grips across the item.

use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::extract::InstanceSummary;
use crate::ros2::cdr::CdrWriter;
use crate::ros2::pointcloud2::{Stamp, header};

/// A pose: position (m) and orientation.
pub type Pose = Isometry3<f64>;

fn pose(w: &mut CdrWriter, p: &Pose) {
    for c in p.translation.vector.iter() {
        w.f64(*c);
    }
    let q = p.rotation.coords; // x y z w
    for c in q.iter() {
        w.f64(*c);
    }
}

/// The grasp pose of one instance (see the module's doc), `None` when its normal is degenerate.
pub fn grasp_pose(summary: &InstanceSummary) -> Option<Pose> {
    let v = |a: [f32; 3]| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
    let approach = (-v(summary.normal)).try_normalize(1e-9)?;
    // The longest axis that is not the approach, made perpendicular to it.
    let y = summary
        .axes
        .iter()
        .map(|&a| v(a))
        .map(|a| a - approach * approach.dot(&a))
        .find_map(|a| a.try_normalize(1e-3))
        .or_else(|| approach.cross(&Vector3::x()).try_normalize(1e-6))
        .or_else(|| approach.cross(&Vector3::y()).try_normalize(1e-6))?;
    let z = approach.cross(&y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[approach, y, z]));
    Some(Isometry3::from_parts(v(summary.centroid).into(), UnitQuaternion::from_rotation_matrix(&r)))
}

/// Encodes poses as a CDR `geometry_msgs/msg/PoseArray`.
pub fn encode_pose_array(poses: &[Pose], stamp: Stamp, frame_id: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, stamp, frame_id);
    w.u32(poses.len() as u32);
    for p in poses {
        pose(&mut w, p);
    }
    w.finish()
}

/// Encodes one transform, `child_frame_id` in `parent_frame_id` (`parent_from_child`), as a CDR
/// `tf2_msgs/msg/TFMessage`.
pub fn encode_tf(
    parent_from_child: &Pose,
    stamp: Stamp,
    parent_frame_id: &str,
    child_frame_id: &str,
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.u32(1);
    header(&mut w, stamp, parent_frame_id);
    w.string(child_frame_id);
    pose(&mut w, parent_from_child);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::OrientedBox;

    fn summary(normal: [f32; 3], axes: [[f32; 3]; 3]) -> InstanceSummary {
        InstanceSummary {
            points: 10,
            centroid: [0.1, -0.2, 0.8],
            normal,
            axes,
            spread: [0.05, 0.02, 0.01],
            obb: OrientedBox { centre: [0.1, -0.2, 0.8], axes, half_extents: [0.05, 0.02, 0.01] },
            depth_min: 0.78,
            depth_max: 0.82,
        }
    }

    #[test]
    fn a_grasp_approaches_against_the_normal_and_grips_across_the_long_axis() {
        // A flat item facing the camera, longest along the camera's y.
        let s = summary([0.0, 0.0, -1.0], [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        let p = grasp_pose(&s).expect("pose");
        assert!((p.translation.vector - Vector3::new(0.1, -0.2, 0.8)).norm() < 1e-7);
        let r = p.rotation.to_rotation_matrix();
        assert!((r.matrix().column(0) - Vector3::z()).norm() < 1e-6, "approach along +z");
        assert!((r.matrix().column(1) - Vector3::y()).norm() < 1e-6, "y along the long axis");
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-9);
        // A long axis along the approach is skipped for the next one.
        let s = summary([0.0, 0.0, -1.0], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        let r = grasp_pose(&s).expect("pose").rotation.to_rotation_matrix();
        assert!((r.matrix().column(1) - Vector3::x()).norm() < 1e-6);
        assert!(grasp_pose(&summary([0.0; 3], [[1.0, 0.0, 0.0]; 3])).is_none());
    }
}
