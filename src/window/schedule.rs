//! The temporal window schedule of paper eq. (1): window `k` holds the `O` overlap frames it
//! shares with window `k − 1` (the last `O` frames of that window) followed by `L` new frames,
//! `S_k = O_{k−1,k} ∪ {I^{t,c}}_{t=kL}^{(k+1)L−1}` with `O_{k−1,k} = {I^{t,c}}_{t=kL−O}^{kL−1}` for
//! `k > 0` and `∅` for `k = 0`. Time runs over the selected frames; the last window holds fewer new
//! frames when the frame count is not a multiple of `L`. Images are ordered time-major, then by
//! camera in the selected order, whose first camera is the reference camera.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Default number of new frames per window, `L` (DESIGN.md §5).
pub const DEFAULT_WINDOW_NEW: usize = 2;
/// Default number of overlap frames, `O` (DESIGN.md §5).
pub const DEFAULT_WINDOW_OVERLAP: usize = 2;

/// A range of scene frame indices, `A..B` (half-open), `A..=B` (inclusive), `A..` or `..B`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FrameRange {
    /// First frame index included; `None` = from the first frame.
    pub start: Option<u32>,
    /// First frame index excluded; `None` = to the last frame.
    pub end: Option<u32>,
}

impl FrameRange {
    /// Every frame.
    pub fn all() -> Self {
        Self::default()
    }

    /// Whether scene frame index `frame` is in the range.
    pub fn contains(&self, frame: u32) -> bool {
        self.start.is_none_or(|s| frame >= s) && self.end.is_none_or(|e| frame < e)
    }
}

impl FromStr for FrameRange {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let expected =
            || format!("{text:?} is not a frame range (expected A..B, A..=B, A.. or ..B)");
        let (start, end, inclusive) = if let Some((a, b)) = text.split_once("..=") {
            (a, b, true)
        } else if let Some((a, b)) = text.split_once("..") {
            (a, b, false)
        } else {
            return Err(expected());
        };
        let number = |s: &str| -> std::result::Result<Option<u32>, String> {
            let s = s.trim();
            if s.is_empty() {
                Ok(None)
            } else {
                s.parse().map(Some).map_err(|_| expected())
            }
        };
        let start = number(start)?;
        let mut end = number(end)?;
        if inclusive {
            end = Some(
                end.ok_or_else(expected)?
                    .checked_add(1)
                    .ok_or_else(expected)?,
            );
        }
        Ok(FrameRange { start, end })
    }
}

impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(start) = self.start {
            write!(f, "{start}")?;
        }
        write!(f, "..")?;
        if let Some(end) = self.end {
            write!(f, "{end}")?;
        }
        Ok(())
    }
}

/// What to schedule. `Default` is the paper's setting on every camera and frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleOptions {
    /// New frames per window, `L ≥ 1`.
    pub window_new: usize,
    /// Overlap frames per window, `1 ≤ O ≤ L`.
    pub window_overlap: usize,
    /// Names of the cameras to use, in this order, the first being the reference camera; `None` =
    /// every camera in the scene's order.
    pub cameras: Option<Vec<String>>,
    /// The scene frames to use.
    pub frames: FrameRange,
}

impl Default for ScheduleOptions {
    fn default() -> Self {
        ScheduleOptions {
            window_new: DEFAULT_WINDOW_NEW,
            window_overlap: DEFAULT_WINDOW_OVERLAP,
            cameras: None,
            frames: FrameRange::all(),
        }
    }
}

/// One image of a window: a scene frame index and an index into the scene's cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ImageId {
    /// Scene frame index.
    pub frame: u32,
    /// Index into the scene's cameras.
    pub camera: u32,
}

/// One window of the schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Position `k` of the window in the schedule.
    pub index: usize,
    /// Scene frame indices in time order; the first `overlap` are shared with window `k − 1`.
    pub frames: Vec<u32>,
    /// Number of leading frames shared with the previous window (0 for the first window).
    pub overlap: usize,
    /// The images, time-major then camera in the schedule's camera order; `images[0]` is the
    /// reference camera's image of the first frame, whose camera frame is the window frame.
    pub images: Vec<ImageId>,
}

impl Window {
    /// Position of an image in [`Window::images`].
    pub fn position(&self, image: ImageId) -> Option<usize> {
        self.images.iter().position(|&i| i == image)
    }
}

/// The windows of a run (paper eq. 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// `L`, new frames per window.
    pub window_new: usize,
    /// `O`, overlap frames per window.
    pub window_overlap: usize,
    /// Indices into the scene's cameras, reference camera first.
    pub cameras: Vec<u32>,
    /// Scene frame indices used, in time order.
    pub frames: Vec<u32>,
    /// The windows in order, `windows[k].index == k`.
    pub windows: Vec<Window>,
}

impl Schedule {
    /// Plans the windows over a scene with frames `scene_frames` (scene frame indices in time
    /// order) and cameras `scene_cameras` (names in the scene's order).
    pub fn plan(
        scene_frames: &[u32],
        scene_cameras: &[&str],
        options: &ScheduleOptions,
    ) -> Result<Schedule> {
        let (l, o) = (options.window_new, options.window_overlap);
        if l == 0 || o == 0 || o > l {
            return Err(Error::Input(format!(
                "windows: --window-new {l} and --window-overlap {o} (expected 1 ≤ overlap ≤ new, as paper eq. 1 requires O ≤ L)"
            )));
        }
        let cameras = select_cameras(scene_cameras, options.cameras.as_deref())?;
        let frames: Vec<u32> = scene_frames
            .iter()
            .copied()
            .filter(|&f| options.frames.contains(f))
            .collect();
        if frames.is_empty() {
            return Err(Error::Input(format!(
                "--frames {}: no scene frame in this range (the scene has frames {})",
                options.frames,
                match (scene_frames.first(), scene_frames.last()) {
                    (Some(a), Some(b)) => format!("{a}..={b}"),
                    _ => "none".into(),
                }
            )));
        }
        let windows = (0..frames.len().div_ceil(l))
            .map(|k| {
                // eq. (1): overlap t ∈ [kL − O, kL), new t ∈ [kL, (k+1)L), clipped to the end.
                let first = if k == 0 { 0 } else { k * l - o };
                let end = ((k + 1) * l).min(frames.len());
                let window_frames = frames[first..end].to_vec();
                let images = window_frames
                    .iter()
                    .flat_map(|&frame| cameras.iter().map(move |&camera| ImageId { frame, camera }))
                    .collect();
                Window {
                    index: k,
                    frames: window_frames,
                    overlap: k * l - first,
                    images,
                }
            })
            .collect();
        Ok(Schedule {
            window_new: l,
            window_overlap: o,
            cameras,
            frames,
            windows,
        })
    }

    /// The images window `k` shares with window `k − 1`, as `(position in k − 1, position in k)`
    /// pairs in window `k`'s order; empty for `k = 0`.
    pub fn shared_images(&self, k: usize) -> Vec<(usize, usize)> {
        if k == 0 || k >= self.windows.len() {
            return Vec::new();
        }
        let (previous, current) = (&self.windows[k - 1], &self.windows[k]);
        current.images[..current.overlap * self.cameras.len()]
            .iter()
            .enumerate()
            .filter_map(|(position, &image)| previous.position(image).map(|p| (p, position)))
            .collect()
    }
}

fn select_cameras(scene_cameras: &[&str], wanted: Option<&[String]>) -> Result<Vec<u32>> {
    let Some(wanted) = wanted else {
        return Ok((0..scene_cameras.len() as u32).collect());
    };
    if wanted.is_empty() {
        return Err(Error::Input(
            "--cameras: no camera named (expected a comma-separated list, reference camera first)"
                .into(),
        ));
    }
    let mut selected = Vec::with_capacity(wanted.len());
    for name in wanted {
        let index = scene_cameras
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| {
                Error::Input(format!(
                    "--cameras: no camera {name:?} in the scene (expected some of {})",
                    scene_cameras.join(", ")
                ))
            })? as u32;
        if selected.contains(&index) {
            return Err(Error::Input(format!(
                "--cameras: camera {name:?} named twice (expected each camera once)"
            )));
        }
        selected.push(index);
    }
    Ok(selected)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(frames: u32, l: usize, o: usize) -> Schedule {
        let frames: Vec<u32> = (0..frames).collect();
        let options = ScheduleOptions {
            window_new: l,
            window_overlap: o,
            ..Default::default()
        };
        Schedule::plan(&frames, &["A", "B"], &options).unwrap()
    }

    #[test]
    fn windows_follow_equation_1() {
        let schedule = plan(8, 2, 2);
        let frames: Vec<Vec<u32>> = schedule.windows.iter().map(|w| w.frames.clone()).collect();
        assert_eq!(
            frames,
            vec![
                vec![0, 1],
                vec![0, 1, 2, 3],
                vec![2, 3, 4, 5],
                vec![4, 5, 6, 7]
            ]
        );
        assert_eq!(
            schedule
                .windows
                .iter()
                .map(|w| w.overlap)
                .collect::<Vec<_>>(),
            [0, 2, 2, 2]
        );
        let schedule = plan(9, 3, 1);
        let frames: Vec<Vec<u32>> = schedule.windows.iter().map(|w| w.frames.clone()).collect();
        assert_eq!(
            frames,
            vec![vec![0, 1, 2], vec![2, 3, 4, 5], vec![5, 6, 7, 8]]
        );
    }

    #[test]
    fn every_frame_is_new_in_exactly_one_window_and_overlaps_are_the_previous_tail() {
        for (n, l, o) in [
            (1, 2, 2),
            (7, 2, 2),
            (10, 3, 2),
            (11, 4, 1),
            (5, 5, 5),
            (3, 1, 1),
        ] {
            let schedule = plan(n, l, o);
            let mut new_frames = Vec::new();
            for (k, window) in schedule.windows.iter().enumerate() {
                new_frames.extend_from_slice(&window.frames[window.overlap..]);
                assert!(window.frames.len() - window.overlap <= l);
                if k > 0 {
                    let previous = &schedule.windows[k - 1].frames;
                    assert_eq!(window.overlap, o, "n={n} l={l} o={o}");
                    assert_eq!(&window.frames[..o], &previous[previous.len() - o..]);
                }
            }
            assert_eq!(new_frames, (0..n).collect::<Vec<_>>(), "n={n} l={l} o={o}");
        }
    }

    #[test]
    fn short_last_window_keeps_its_overlap() {
        let schedule = plan(5, 2, 2);
        let last = schedule.windows.last().unwrap();
        assert_eq!(last.frames, vec![2, 3, 4]);
        assert_eq!(last.overlap, 2);
    }

    #[test]
    fn images_are_time_major_with_the_selected_reference_camera_first() {
        let options = ScheduleOptions {
            cameras: Some(vec!["C".into(), "A".into()]),
            frames: "3..=6".parse().unwrap(),
            ..Default::default()
        };
        let frames: Vec<u32> = (0..10).collect();
        let schedule = Schedule::plan(&frames, &["A", "B", "C"], &options).unwrap();
        assert_eq!(schedule.cameras, vec![2, 0]);
        assert_eq!(schedule.frames, vec![3, 4, 5, 6]);
        let ids: Vec<(u32, u32)> = schedule.windows[1]
            .images
            .iter()
            .map(|i| (i.frame, i.camera))
            .collect();
        assert_eq!(
            ids,
            vec![
                (3, 2),
                (3, 0),
                (4, 2),
                (4, 0),
                (5, 2),
                (5, 0),
                (6, 2),
                (6, 0)
            ]
        );
        assert_eq!(
            schedule.shared_images(1),
            vec![(0, 0), (1, 1), (2, 2), (3, 3)]
        );
        let schedule = plan(8, 2, 2);
        assert_eq!(
            schedule.shared_images(2),
            vec![(4, 0), (5, 1), (6, 2), (7, 3)]
        );
    }

    #[test]
    fn bad_options_are_input_errors() {
        let frames: Vec<u32> = (0..4).collect();
        let bad = |options: ScheduleOptions| {
            let error = Schedule::plan(&frames, &["A"], &options).unwrap_err();
            assert_eq!(error.exit_code(), 2);
            error.to_string()
        };
        assert!(
            bad(ScheduleOptions {
                window_overlap: 3,
                ..Default::default()
            })
            .contains("overlap")
        );
        assert!(
            bad(ScheduleOptions {
                cameras: Some(vec!["Z".into()]),
                ..Default::default()
            })
            .contains("\"Z\"")
        );
        assert!(
            bad(ScheduleOptions {
                cameras: Some(vec!["A".into(), "A".into()]),
                ..Default::default()
            })
            .contains("twice")
        );
        assert!(
            bad(ScheduleOptions {
                frames: "10..".parse().unwrap(),
                ..Default::default()
            })
            .contains("--frames")
        );
    }

    #[test]
    fn frame_ranges_parse_and_print() {
        let range: FrameRange = "2..5".parse().unwrap();
        assert_eq!(
            range,
            FrameRange {
                start: Some(2),
                end: Some(5)
            }
        );
        assert_eq!("2..=5".parse::<FrameRange>().unwrap().end, Some(6));
        assert_eq!(
            "..5".parse::<FrameRange>().unwrap(),
            FrameRange {
                start: None,
                end: Some(5)
            }
        );
        assert_eq!("3..".parse::<FrameRange>().unwrap().to_string(), "3..");
        assert!("3-5".parse::<FrameRange>().is_err());
        assert!("a..4".parse::<FrameRange>().is_err());
        assert!("2..=".parse::<FrameRange>().is_err());
    }
}
