//! Alignment of the window predictions into one world frame, the first window's reference image
//! (paper §3). [`align_talo`] is the TALO pipeline; its stages each live in their own module and
//! are pure functions of their inputs, except the control-point pool, which is the algorithm's
//! state. [`align_sim3`] (VGGT-Long) and [`align_sl4`] (VGGT-SLAM) are the baselines, in the same
//! frame so that comparisons differ only in the alignment.
//! Depends on `window`, `run` and `geom` only: never on a dataset, a model or ground truth.

mod aggregation;
mod control;
mod deform;
mod pairwise;
mod placed;
mod propagation;
mod registration;
mod rig;
mod scale;
mod sim3;
mod sl4;
mod smoothing;
mod talo;
#[cfg(test)]
mod testing;

pub use placed::kept_threshold;
pub use sim3::{Sim3Config, align_sim3};
pub use sl4::{Sl4Config, align_sl4};
pub use talo::{AlignStats, Outcome, TpsRefit, WindowStats, align_talo};

use serde::{Deserialize, Serialize};

use crate::geom::{Rigid3, ThinPlateSpline};
use crate::run::WindowAlignment;
use crate::window::{SparsePixels, WindowPrediction};

/// A window as soon as the alignment has placed it (before the TPS refits, which move points,
/// not poses, and before rig averaging, which needs every window): what `reconstruct --stream`
/// prints, and what the map is made of.
pub struct Placement<'a> {
    pub alignment: &'a WindowAlignment,
    pub stats: &'a WindowStats,
    /// `(frame, camera, T_world_from_camera)` of every image of the frames the window owns.
    pub images: Vec<(u32, u32, Rigid3)>,
    /// The window's images and poses, as the model made them, without their pixels.
    pub prediction: &'a WindowPrediction,
    /// The window's pixels at or above its confidence threshold, as the model made them.
    pub trusted: &'a SparsePixels,
}

impl Placement<'_> {
    /// The placement of `alignment`'s `window`.
    fn new<'a>(
        alignment: &'a WindowAlignment,
        stats: &'a WindowStats,
        window: &'a placed::Placed,
    ) -> Placement<'a> {
        let prediction = &window.prediction;
        let images = (0..prediction.len())
            .filter(|&s| alignment.owned_frames.contains(&prediction.frame[s]))
            .map(|s| {
                (
                    prediction.frame[s],
                    prediction.camera[s],
                    alignment.T_world_from_camera(prediction, s),
                )
            })
            .collect();
        Placement {
            alignment,
            stats,
            images,
            prediction,
            trusted: &window.trusted,
        }
    }
}

/// What the alignment reports as it goes.
// Each event lives for one call of the callback; boxing the placement would allocate for nothing.
#[allow(clippy::large_enum_variant)]
pub enum Event<'a> {
    /// A window, as soon as it is placed.
    Placed(Placement<'a>),
    /// Window `window`, placed earlier, whose points nothing moves any more: its deformation
    /// (none for registration alone and the baselines) is final, applied through a lattice of
    /// spacing `lattice_spacing` (0: exactly). Windows become final in order.
    Final {
        window: usize,
        tps: Option<&'a ThinPlateSpline>,
        lattice_spacing: f64,
    },
}

/// Called with each [`Event`]; an error stops the alignment.
pub type OnEvent<'a> = dyn FnMut(Event<'_>) -> crate::error::Result<()> + Send + 'a;

/// When the TPS deformations are (re)fitted from the control points gathered so far. Every
/// schedule but `Never` gives the same deformations: a fit depends only on the submap's control
/// points, and each submap is fitted again whenever they changed since its last fit, at the latest
/// once they are final. The schedules differ in the intermediate fits, which nothing talo writes
/// shows; they are for a consumer that wants the map corrected as it grows (paper §3.5,
/// "proactive" correction).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TpsSchedule {
    /// Each submap once, as soon as its control points are final (no track of it alive two or
    /// more windows later), during the run; the rest after the last window (the default). The
    /// authors' released code fits every submap once at the end, which gives the same fits.
    Final,
    /// After every window, the three newest submaps, and each once more when final if its
    /// control points changed since.
    Online,
    /// After every N windows, every submap not yet final, and each once more when final if its
    /// control points changed since.
    Every(usize),
    /// Never: registration alone (for comparison).
    Never,
}

impl std::str::FromStr for TpsSchedule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "online" => Ok(TpsSchedule::Online),
            // `end`, this schedule's name before submaps were fitted as soon as final.
            "final" | "end" => Ok(TpsSchedule::Final),
            "never" => Ok(TpsSchedule::Never),
            _ => match s
                .strip_prefix("every:")
                .and_then(|n| n.parse::<usize>().ok())
            {
                Some(n) if n > 0 => Ok(TpsSchedule::Every(n)),
                _ => Err(format!(
                    "{s:?} is not final, online, every:N with N ≥ 1, or never"
                )),
            },
        }
    }
}

impl std::fmt::Display for TpsSchedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TpsSchedule::Online => f.write_str("online"),
            TpsSchedule::Final => f.write_str("final"),
            TpsSchedule::Every(n) => write!(f, "every:{n}"),
            TpsSchedule::Never => f.write_str("never"),
        }
    }
}

impl Serialize for TpsSchedule {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for TpsSchedule {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        String::deserialize(deserializer)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// Which shared images the registration (§3.2) averages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Registration {
    /// Every image two windows share, robustly averaged (talo's default).
    AllImages,
    /// The reference camera's images only, as in the paper.
    Reference,
}

/// TALO's settings. `Default` is the paper's (DESIGN.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaloConfig {
    /// Points at or above this percentile of a window's non-zero confidences are used.
    pub confidence_percentile: f64,
    /// Estimate a scale per window (models without metric scale: VGGT, π³).
    pub estimate_scale: bool,
    /// Bounds of the scale correction relative to the overlap cameras' baseline ratio.
    pub scale_clip: [f64; 2],
    /// Control-point cell `δ = max(voxel_fraction · r, voxel_min)`, r the 0.9-quantile radius of the
    /// first overlap's points (eq. 3); δ is also the propagation acceptance distance.
    pub voxel_fraction: f64,
    pub voxel_min: f64,
    /// Side of the square pixel neighbourhood searched when propagating (§3.4).
    pub search_px: usize,
    /// Modified z-score bound of the MAD filter (§3.5).
    pub mad_threshold: f64,
    /// Neighbours Q of the Gaussian smoothing (and M, whose distance sets σ).
    pub smoothing_neighbours: usize,
    /// TPS bending-energy weight λ (eq. 7).
    pub tps_lambda: f64,
    pub tps_at: TpsSchedule,
    /// TPS kernel centres per submap, fitted in least squares to all its control points
    /// (farthest-point sample); `None` = the exact solve with a centre at every control point.
    pub tps_centres: Option<usize>,
    /// Spacing of the lattice the deformation is applied through, in control-point cells
    /// (0 = evaluate the spline at every point).
    pub tps_lattice_cells: f64,
    /// Average each camera's pose relative to the reference camera over all windows.
    pub rig_averaging: bool,
    pub registration: Registration,
}

impl Default for TaloConfig {
    fn default() -> Self {
        TaloConfig {
            confidence_percentile: 60.0,
            estimate_scale: true,
            scale_clip: [0.7, 1.3],
            voxel_fraction: 0.05,
            voxel_min: 0.05,
            search_px: 7,
            mad_threshold: 3.5,
            smoothing_neighbours: 32,
            tps_lambda: 1e-3,
            tps_at: TpsSchedule::Final,
            tps_centres: Some(512),
            tps_lattice_cells: 1.0,
            rig_averaging: true,
            registration: Registration::AllImages,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_parse_and_print_back() {
        for text in ["final", "online", "never", "every:3"] {
            assert_eq!(text.parse::<TpsSchedule>().unwrap().to_string(), text);
        }
        assert_eq!("end".parse::<TpsSchedule>(), Ok(TpsSchedule::Final));
        assert!("every:0".parse::<TpsSchedule>().is_err());
        assert!("sometimes".parse::<TpsSchedule>().is_err());
    }
}
