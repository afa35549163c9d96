//! Control-point propagation (paper §3.4) and the global control-point pool. An overlap image is
//! the same image in both windows, so the same pixel gives a control point's observation in the
//! next window. Forward: a track alive in the previous window is projected into that window's
//! images of the next overlap; the confident pixel within the `side × side` neighbourhood whose
//! point is nearest is accepted if nearer than the cell δ, and the same pixel in the new window is
//! its next observation; otherwise the track ends. Backward: a new control point also gets its
//! observation in the window before, through the previous overlap.
//!
//! The matched pixel's point is up to a pixel footprint away from the tracked point, so the new
//! observation is the other window's point at that pixel plus that small offset (measured in the
//! window the track came from): exactly consistent windows then observe a control point at exactly
//! the same place, and otherwise the offset is carried to first order.

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use rayon::prelude::*;

use super::placed::{Overlap, Placed, View};
use crate::geom::{CellHasher, Vec3};

/// One observation of a control point: the window, the image in it, the pixel (`v·W + u`), the
/// point's position in the world as that window predicts it (registered and scaled, undeformed),
/// and the centre of the image's camera in the world, whose distance to the point weighs the
/// observation in the canonical position ([`super::aggregation`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    pub window: u32,
    pub image: u16,
    pub pixel: u32,
    pub position: Vec3,
    pub camera: Vec3,
}

/// A control point's observations, in window order.
#[derive(Clone, Debug, Default)]
pub struct Track {
    pub observations: Vec<Observation>,
    /// The step (window index) at which the track last gained an observation.
    pub changed_at: usize,
}

/// The global pool of control points with every observation (§3.4). A track has at most one
/// observation per window.
#[derive(Default)]
pub struct ControlPool {
    /// The tracks not yet forgotten, by id: the pool holds the tracks of the submaps not yet final,
    /// however long the drive.
    tracks: HashMap<u32, Track, BuildHasherDefault<CellHasher>>,
    /// Tracks made so far (the next one's id).
    created: u32,
    /// Tracks with an observation in the newest window.
    alive: Vec<u32>,
    /// Per window, the tracks observed in it.
    by_window: Vec<Vec<u32>>,
}

impl ControlPool {
    /// Track `id`, which is not forgotten.
    pub fn track(&self, id: u32) -> &Track {
        &self.tracks[&id]
    }

    /// Tracks made so far, forgotten ones included.
    pub fn created(&self) -> usize {
        self.created as usize
    }

    /// Every observation in `window`, with its track id.
    pub fn observations_in(&self, window: usize) -> impl Iterator<Item = (u32, &Observation)> {
        let tracks = self.by_window.get(window).map_or(&[][..], Vec::as_slice);
        tracks.iter().filter_map(move |&t| {
            self.track(t)
                .observations
                .iter()
                .find(|o| o.window as usize == window)
                .map(|o| (t, o))
        })
    }

    /// The newest window any track observed in `window` is observed in (`None` when it has no
    /// track).
    pub fn newest_window_seen_from(&self, window: usize) -> Option<usize> {
        let tracks = self.by_window.get(window).map_or(&[][..], Vec::as_slice);
        tracks
            .iter()
            .filter_map(|&t| self.track(t).observations.last())
            .map(|o| o.window as usize)
            .max()
    }

    /// Forgets submap `window` once it is final and every earlier one was retired: its tracks seen
    /// in no later window (those tracks' earlier windows are retired too) and its list of tracks.
    /// The other tracks keep their ids.
    pub fn retire(&mut self, window: usize) {
        let Some(tracks) = self.by_window.get_mut(window).map(std::mem::take) else {
            return;
        };
        for t in tracks {
            let ended =
                (self.track(t).observations.last()).is_some_and(|o| o.window as usize <= window);
            if ended {
                self.tracks.remove(&t);
            }
        }
    }

    /// Adds a track of any number of observations (tests of what the submaps make of them).
    #[cfg(test)]
    pub fn add_track(&mut self, observations: &[Observation]) -> u32 {
        let [first, second, rest @ ..] = observations else {
            panic!("a track has at least two observations");
        };
        let id = self.add_tracks(vec![[*first, *second]], 0)[0];
        for o in rest {
            self.record(id, *o, 0);
        }
        id
    }

    fn record(&mut self, track: u32, observation: Observation, step: usize) {
        let t = self.tracks.get_mut(&track).expect("a track not forgotten");
        let position = t
            .observations
            .partition_point(|o| o.window < observation.window);
        t.observations.insert(position, observation);
        t.changed_at = step;
        let window = observation.window as usize;
        if self.by_window.len() <= window {
            self.by_window.resize_with(window + 1, Vec::new);
        }
        self.by_window[window].push(track);
    }

    /// Forward propagation into `window` (step k) from `previous`: returns the positions, in the
    /// previous window's prediction, of the tracks that continued (they occupy their voxels).
    pub fn propagate_forward(
        &mut self,
        previous: &Placed,
        window: &Placed,
        overlap: &Overlap,
        cell: f64,
        side: usize,
    ) -> Vec<Vec3> {
        let views: Vec<View> = overlap
            .pairs
            .iter()
            .map(|&(a, _)| previous.view(a))
            .collect();
        let matches: Vec<Option<(u32, Observation, Vec3)>> = self
            .alive
            .par_iter()
            .map(|&track| {
                let last = self
                    .track(track)
                    .observations
                    .iter()
                    .rev()
                    .find(|o| o.window as usize == previous.index)?;
                let (a, b, pixel, _) = overlap
                    .images()
                    .zip(&views)
                    .filter_map(|(((a, b), confident), view)| {
                        let uv = view.project(&last.position)?;
                        view.nearest_in_neighbourhood(uv, side, &last.position, confident)
                            .map(|(pixel, d)| (a, b, pixel, d))
                    })
                    .min_by(|x, y| x.3.total_cmp(&y.3))
                    .filter(|m| m.3 < cell)?;
                let matched = previous.point_in_world(a, pixel);
                let position = window.point_in_world(b, pixel) + (last.position - matched);
                let observation = window.observation(b, pixel, position);
                Some((track, observation, matched))
            })
            .collect();
        let mut occupied = Vec::new();
        let mut alive = Vec::new();
        for (track, observation, position_in_previous) in matches.into_iter().flatten() {
            self.record(track, observation, window.index);
            occupied.push(position_in_previous);
            alive.push(track);
        }
        self.alive = alive;
        occupied
    }

    /// Adds new control points (their two observations) as tracks alive in the newest window;
    /// returns their track ids.
    pub fn add_tracks(&mut self, points: Vec<[Observation; 2]>, step: usize) -> Vec<u32> {
        let mut ids = Vec::with_capacity(points.len());
        for observations in points {
            let id = self.created;
            self.created += 1;
            self.tracks.insert(
                id,
                Track {
                    observations: Vec::new(),
                    changed_at: step,
                },
            );
            for o in observations {
                self.record(id, o, step);
            }
            self.alive.push(id);
            ids.push(id);
        }
        ids
    }

    /// Backward propagation of `tracks` (new in the overlap of `previous` and the newest window)
    /// into `before`, through `overlap_before` (the images `before` and `previous` share).
    // The windows and the search of `propagate_forward`, with the tracks and the step.
    #[allow(clippy::too_many_arguments)]
    pub fn propagate_backward(
        &mut self,
        tracks: &[u32],
        before: &Placed,
        previous: &Placed,
        overlap_before: &Overlap,
        cell: f64,
        side: usize,
        step: usize,
    ) {
        let views: Vec<View> = overlap_before
            .pairs
            .iter()
            .map(|&(_, b)| previous.view(b))
            .collect();
        let matches: Vec<Option<(u32, Observation)>> = tracks
            .par_iter()
            .map(|&track| {
                let first = self
                    .track(track)
                    .observations
                    .iter()
                    .find(|o| o.window as usize == previous.index)?;
                let (a, b, pixel, _) = overlap_before
                    .images()
                    .zip(&views)
                    .filter_map(|(((a, b), confident), view)| {
                        let uv = view.project(&first.position)?;
                        view.nearest_in_neighbourhood(uv, side, &first.position, confident)
                            .map(|(pixel, d)| (a, b, pixel, d))
                    })
                    .min_by(|x, y| x.3.total_cmp(&y.3))
                    .filter(|m| m.3 < cell)?;
                let position = before.point_in_world(a, pixel)
                    + (first.position - previous.point_in_world(b, pixel));
                Some((track, before.observation(a, pixel, position)))
            })
            .collect();
        for (track, observation) in matches.into_iter().flatten() {
            self.record(track, observation, step);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::control::{control_cell, generate};
    use super::super::placed::{Overlap, Placed};
    use super::super::testing::{register_all_images, window};
    use super::*;

    fn placed_chain() -> Vec<Placed> {
        let mut windows: Vec<Placed> = (0..3)
            .map(|k| {
                let frames = 2 * k as u32..2 * k as u32 + 4;
                Placed::new(
                    k,
                    crate::window::SparseWindow::of(window(frames, 1.0, 0.0)),
                    60.0,
                )
                .unwrap()
            })
            .collect();
        for k in 1..3 {
            let overlap = Overlap::between(&windows[k - 1], &windows[k]);
            let H = register_all_images(&windows[k - 1], &windows[k], &overlap);
            windows[k].T_world_from_window = windows[k - 1].T_world_from_window * H;
        }
        windows
    }

    fn observation(window: u32, pixel: u32) -> Observation {
        Observation {
            window,
            image: 0,
            pixel,
            position: Vec3::new(pixel as f64, window as f64, 1.0),
            camera: Vec3::zeros(),
        }
    }

    /// Retiring a submap forgets its list and the tracks seen in no later window, and nothing
    /// else: a track also seen later keeps every observation for the submaps still to be fitted.
    #[test]
    fn retiring_a_submap_forgets_only_the_tracks_that_end_in_it() {
        let mut pool = ControlPool::default();
        let ended = pool.add_tracks(vec![[observation(0, 1), observation(1, 1)]], 1)[0];
        let going_on = pool.add_tracks(vec![[observation(1, 2), observation(2, 2)]], 2)[0];
        pool.record(going_on, observation(3, 2), 3);
        assert_eq!(pool.newest_window_seen_from(0), Some(1));
        assert_eq!(pool.newest_window_seen_from(1), Some(3));
        assert_eq!(pool.newest_window_seen_from(7), None);
        pool.retire(0);
        assert_eq!(pool.track(ended).observations.len(), 2, "ends in window 1");
        pool.retire(1);
        assert!(!pool.tracks.contains_key(&ended), "forgotten");
        assert_eq!(pool.track(going_on).observations.len(), 3);
        assert_eq!((pool.tracks.len(), pool.created()), (1, 2));
        assert_eq!(
            pool.observations_in(1).count(),
            0,
            "window 1's list is gone"
        );
        assert_eq!(pool.observations_in(2).count(), 1);
        assert_eq!(pool.observations_in(3).count(), 1);
        assert_eq!(pool.newest_window_seen_from(1), None);
    }

    #[test]
    fn tracks_propagate_forward_and_backward_through_consistent_windows() {
        let windows = placed_chain();
        let overlap_01 = Overlap::between(&windows[0], &windows[1]);
        let overlap_12 = Overlap::between(&windows[1], &windows[2]);
        let cell = control_cell(&windows[0], &overlap_01, 0.05, 0.05);
        let mut pool = ControlPool::default();
        let first = pool.add_tracks(
            generate(&windows[0], &windows[1], &overlap_01, cell, &[]),
            1,
        );
        let occupied = pool.propagate_forward(&windows[1], &windows[2], &overlap_12, cell, 7);
        assert!(
            !occupied.is_empty(),
            "some control points of the first overlap are seen again in the second"
        );
        let continued = first
            .iter()
            .filter(|&&t| pool.track(t).observations.len() == 3)
            .count();
        assert_eq!(continued, occupied.len());
        let new = pool.add_tracks(
            generate(&windows[1], &windows[2], &overlap_12, cell, &occupied),
            2,
        );
        pool.propagate_backward(&new, &windows[0], &windows[1], &overlap_01, cell, 7, 2);
        let back = new
            .iter()
            .filter(|&&t| pool.track(t).observations[0].window == 0)
            .count();
        assert!(
            back > 0,
            "new control points are observed in the window before"
        );
        for track in pool.tracks.values() {
            let o = &track.observations;
            assert!(o.windows(2).all(|w| w[0].window < w[1].window));
            // Exact windows observe a control point at the same place in every window.
            assert!(
                o.iter().all(|x| (x.position - o[0].position).norm() < 1e-4),
                "{o:?}"
            );
        }
        for w in 0..3 {
            let observed: Vec<u32> = pool
                .observations_in(w)
                .map(|(t, o)| {
                    assert_eq!(o.window as usize, w);
                    t
                })
                .collect();
            let expected = pool
                .tracks
                .values()
                .filter(|t| t.observations.iter().any(|o| o.window as usize == w))
                .count();
            assert_eq!(observed.len(), expected);
        }
    }
}
