//! Point-agnostic submap registration (paper §3.2, eq. 2): from the reference-camera images two
//! consecutive windows share, `H_i = T_prev_window_from_camera_i · inv(T_window_from_camera_i)`;
//! the window's transform into the previous one is their chordal L2 mean rotation and mean
//! translation.

use super::placed::{Overlap, Placed};
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Vec3, chordal_mean};

/// `T_prev_window_from_window` of `window` from the overlap's reference-camera poses.
pub fn register(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
    reference_camera: u32,
) -> Result<Rigid3> {
    let transforms: Vec<Rigid3> = overlap
        .reference_pairs(&previous.prediction, reference_camera)
        .map(|(a, b)| {
            previous.prediction.T_window_from_camera[a]
                * window.prediction.T_window_from_camera[b].inverse()
        })
        .collect();
    let rotations: Vec<_> = transforms.iter().map(|H| H.rotation).collect();
    let rotation = chordal_mean(&rotations).ok_or_else(|| {
        Error::Failed(format!(
            "window {}: no reference-camera image is shared with window {} (expected the overlap frames to include the reference camera)",
            window.index, previous.index
        ))
    })?;
    let translation =
        transforms.iter().map(|H| H.translation).sum::<Vec3>() / transforms.len() as f64;
    Ok(Rigid3::new(rotation, translation))
}

#[cfg(test)]
mod tests {
    use super::super::placed::Placed;
    use super::super::testing::{two_windows, window_pair_truth};
    use super::*;

    #[test]
    fn recovers_the_transform_between_consistent_windows() {
        let (previous, window, overlap, truth) = two_windows(1.0, 0.0);
        let H = register(&previous, &window, &overlap, 0).unwrap();
        assert!((H.to_matrix() - truth.to_matrix()).abs().max() < 1e-9);
    }

    #[test]
    fn averages_noisy_pairs_and_refuses_windows_without_shared_reference_images() {
        let (previous, window, overlap, truth) = two_windows(1.0, 0.01);
        let H = register(&previous, &window, &overlap, 0).unwrap();
        assert!((H.translation - truth.translation).norm() < 0.05);
        let (p, w) = window_pair_truth();
        let lonely = Placed::new(1, w, 60.0);
        assert!(
            register(
                &Placed::new(0, p, 60.0),
                &lonely,
                &Overlap { pairs: vec![] },
                0
            )
            .is_err()
        );
    }
}
