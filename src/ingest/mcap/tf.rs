//! The TF tree of a recording: every parent → child transform over time, from `/tf_static`
//! (valid at all times), `/tf` and Foxglove `FrameTransform(s)`, and lookups of the transform
//! between any two connected frames at a time: the chain through the tree, each link taken at an
//! exact sample, interpolated between its two neighbours (linear translation, slerp rotation), or
//! held from its nearest sample within a tolerance.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

use nalgebra::{Rotation3, UnitQuaternion};

use crate::geom::{Rigid3, Vec3};

/// A parent → child link: `T_parent_from_child` at times, or once for all times.
#[derive(Default)]
struct Link {
    /// (time ns, T_parent_from_child), sorted by time after [`TfTree::finish`].
    samples: Vec<(i64, Rigid3)>,
    /// From a static transform (`/tf_static`): valid at all times.
    fixed: Option<Rigid3>,
}

/// Transforms between the frames of a recording.
#[derive(Default)]
pub(super) struct TfTree {
    links: BTreeMap<(String, String), Link>,
    neighbours: HashMap<String, BTreeSet<String>>,
}

impl TfTree {
    /// Adds `T_parent_from_child` at `time_ns`, or for all times when `fixed`.
    pub fn add(
        &mut self,
        parent: &str,
        child: &str,
        time_ns: i64,
        T_parent_from_child: Rigid3,
        fixed: bool,
    ) {
        let link = self
            .links
            .entry((parent.to_string(), child.to_string()))
            .or_default();
        if fixed {
            link.fixed = Some(T_parent_from_child);
        } else {
            link.samples.push((time_ns, T_parent_from_child));
        }
        self.neighbours
            .entry(parent.to_string())
            .or_default()
            .insert(child.to_string());
        self.neighbours
            .entry(child.to_string())
            .or_default()
            .insert(parent.to_string());
    }

    /// Sorts the samples by time (a recording need not be in time order).
    pub fn finish(&mut self) {
        for link in self.links.values_mut() {
            link.samples.sort_by_key(|&(t, _)| t);
        }
    }

    pub fn has_frame(&self, frame: &str) -> bool {
        self.neighbours.contains_key(frame)
    }

    /// `T_target_from_source` at `time_ns`, if the frames are connected and every link of the
    /// chain has a value there (within `tolerance_ns` of its first or last sample).
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        time_ns: i64,
        tolerance_ns: i64,
    ) -> Option<Rigid3> {
        let path = self.path(source, target)?;
        let mut T_target_from_source = Rigid3::identity();
        for hop in path.windows(2) {
            let (from, to) = (&hop[0], &hop[1]);
            let T_to_from_from = if let Some(link) = self.links.get(&(to.clone(), from.clone())) {
                link.at(time_ns, tolerance_ns)?
            } else {
                self.links
                    .get(&(from.clone(), to.clone()))?
                    .at(time_ns, tolerance_ns)?
                    .inverse()
            };
            T_target_from_source = T_to_from_from * T_target_from_source;
        }
        Some(T_target_from_source)
    }

    /// The frames from `source` to `target`, both included (breadth-first: the shortest chain).
    fn path(&self, source: &str, target: &str) -> Option<Vec<String>> {
        if source == target {
            return Some(vec![source.to_string()]);
        }
        let mut came_from: HashMap<&str, &str> = HashMap::new();
        let mut queue = VecDeque::from([source]);
        while let Some(frame) = queue.pop_front() {
            for next in self.neighbours.get(frame).into_iter().flatten() {
                if next == source || came_from.contains_key(next.as_str()) {
                    continue;
                }
                came_from.insert(next, frame);
                if next == target {
                    let mut path = vec![target.to_string()];
                    let mut at = target;
                    while let Some(&previous) = came_from.get(at) {
                        path.push(previous.to_string());
                        at = previous;
                    }
                    path.reverse();
                    return Some(path);
                }
                queue.push_back(next);
            }
        }
        None
    }
}

impl Link {
    fn at(&self, time_ns: i64, tolerance_ns: i64) -> Option<Rigid3> {
        if let Some(fixed) = self.fixed {
            return Some(fixed);
        }
        let samples = &self.samples;
        match samples.len() {
            0 => return None,
            // A transform published once (a Foxglove calibration) holds for the whole recording.
            1 => return Some(samples[0].1),
            _ => {}
        }
        let after = samples.partition_point(|&(t, _)| t < time_ns);
        if let Some(&(t, T)) = samples.get(after)
            && t == time_ns
        {
            return Some(T);
        }
        match (after.checked_sub(1).map(|i| samples[i]), samples.get(after)) {
            (Some((t0, T0)), Some(&(t1, T1))) => {
                let s = (time_ns - t0) as f64 / (t1 - t0) as f64;
                Some(interpolate(&T0, &T1, s))
            }
            (Some((t0, T0)), None) if time_ns - t0 <= tolerance_ns => Some(T0),
            (None, Some(&(t1, T1))) if t1 - time_ns <= tolerance_ns => Some(T1),
            _ => None,
        }
    }
}

/// The transform a fraction `s` of the way from `a` to `b`.
fn interpolate(a: &Rigid3, b: &Rigid3, s: f64) -> Rigid3 {
    let qa = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(a.rotation));
    let qb = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(b.rotation));
    let rotation = qa.slerp(&qb, s).to_rotation_matrix().into_inner();
    let translation: Vec3 = a.translation + (b.translation - a.translation) * s;
    Rigid3::new(rotation, translation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Mat3, rotation_from_quat_xyzw};

    fn moved(x: f64) -> Rigid3 {
        Rigid3::new(Mat3::identity(), Vec3::new(x, 0.0, 0.0))
    }

    #[test]
    fn a_chain_composes_through_the_tree_in_either_direction() {
        let mut tree = TfTree::default();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let turn = Rigid3::new(
            rotation_from_quat_xyzw([0.0, 0.0, h, h]),
            Vec3::new(0.0, 1.0, 0.0),
        );
        tree.add("map", "odom", 0, moved(10.0), true);
        tree.add("odom", "base_link", 0, turn, false);
        tree.add("odom", "base_link", 100, turn, false);
        tree.add("base_link", "camera", 0, moved(2.0), true);
        tree.finish();
        let T_map_from_camera = tree.lookup("map", "camera", 50, 0).unwrap();
        // camera origin → base (2, 0, 0) → odom: turned 90° about z, (0, 2, 0) + (0, 1, 0) → map.
        let origin = T_map_from_camera.transform_point(&Vec3::zeros());
        assert!(
            (origin - Vec3::new(10.0, 3.0, 0.0)).norm() < 1e-12,
            "{origin}"
        );
        let back = tree.lookup("camera", "map", 50, 0).unwrap();
        assert!((back * T_map_from_camera).translation.norm() < 1e-12);
        assert!(tree.lookup("map", "nowhere", 0, 0).is_none());
    }

    #[test]
    fn samples_interpolate_inside_and_hold_within_the_tolerance_outside() {
        let mut tree = TfTree::default();
        tree.add("odom", "base_link", 300, moved(3.0), false);
        tree.add("odom", "base_link", 100, moved(1.0), false);
        tree.finish();
        let x = |t, tol| {
            tree.lookup("odom", "base_link", t, tol)
                .map(|T| T.translation.x)
        };
        assert_eq!(x(100, 0), Some(1.0));
        assert!((x(200, 0).unwrap() - 2.0).abs() < 1e-12);
        assert_eq!(x(350, 50), Some(3.0));
        assert_eq!(x(351, 50), None);
        assert_eq!(x(40, 50), None);
    }
}
