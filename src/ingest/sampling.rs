//! Frame rate selection shared by the ingest adapters of continuous recordings (video, MCAP):
//! `--hz F` keeps the first image of every 1/F-second interval, counted from the first image, so
//! a recording at exactly F Hz keeps every image and one at a multiple of F keeps every k-th;
//! `--hz all` keeps every image.

use std::fmt;
use std::str::FromStr;

/// The frame rate an ingest keeps (`--hz`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rate {
    /// At most one frame per 1/F-second interval, F in Hz.
    Hz(f64),
    /// Every image of the recording.
    All,
}

/// A timestamp this close below an interval boundary (a fraction of the interval) counts as on
/// it, so that rounding in timestamps never drops a frame of an exactly periodic recording.
const BOUNDARY_TOLERANCE: f64 = 1e-3;

impl Rate {
    /// Indices of the timestamps to keep, in order. `timestamps_ns` must be sorted.
    pub fn select(&self, timestamps_ns: &[i64]) -> Vec<usize> {
        let Some(&first_ns) = timestamps_ns.first() else {
            return Vec::new();
        };
        match *self {
            Rate::All => (0..timestamps_ns.len()).collect(),
            Rate::Hz(hz) => {
                let mut kept = Vec::new();
                let mut last_interval = None;
                for (i, &t_ns) in timestamps_ns.iter().enumerate() {
                    let interval = self.interval_of(t_ns - first_ns, hz);
                    if last_interval.is_none_or(|last| interval > last) {
                        kept.push(i);
                        last_interval = Some(interval);
                    }
                }
                kept
            }
        }
    }

    fn interval_of(&self, since_first_ns: i64, hz: f64) -> i64 {
        (since_first_ns as f64 * 1e-9 * hz + BOUNDARY_TOLERANCE).floor() as i64
    }

    /// The same selection as an ffmpeg `select` filter expression over the frame time `t`
    /// (seconds from the first decoded frame), or `None` for [`Rate::All`].
    pub fn ffmpeg_select(&self) -> Option<String> {
        match *self {
            Rate::All => None,
            Rate::Hz(hz) => Some(format!(
                "isnan(prev_selected_t)+gt(floor(t*{hz}+{BOUNDARY_TOLERANCE}),floor(prev_selected_t*{hz}+{BOUNDARY_TOLERANCE}))"
            )),
        }
    }
}

impl FromStr for Rate {
    type Err = String;

    /// `all`, or a positive number of Hz.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if text.eq_ignore_ascii_case("all") {
            return Ok(Rate::All);
        }
        match text.parse::<f64>() {
            Ok(hz) if hz.is_finite() && hz > 0.0 => Ok(Rate::Hz(hz)),
            _ => Err(format!(
                "{text:?} is not a rate (expected a positive number of Hz, or `all`)"
            )),
        }
    }
}

impl fmt::Display for Rate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Rate::Hz(hz) => write!(f, "{hz}"),
            Rate::All => write!(f, "all"),
        }
    }
}

impl serde::Serialize for Rate {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Rate::Hz(hz) => serializer.serialize_f64(*hz),
            Rate::All => serializer.serialize_str("all"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_hz(hz: f64, count: usize) -> Vec<i64> {
        (0..count)
            .map(|i| (i as f64 * 1e9 / hz).round() as i64)
            .collect()
    }

    #[test]
    fn a_recording_at_the_rate_keeps_every_image() {
        let times = at_hz(2.0, 7);
        assert_eq!(Rate::Hz(2.0).select(&times), (0..7).collect::<Vec<_>>());
        // Rounded timestamps of a 3 Hz recording sit just below the interval boundaries.
        let times: Vec<i64> = at_hz(3.0, 10)
            .iter()
            .map(|t| t + 1_700_000_000_000_000_000)
            .collect();
        assert_eq!(Rate::Hz(3.0).select(&times).len(), 10);
    }

    #[test]
    fn a_faster_recording_keeps_every_kth_image() {
        let times = at_hz(30.0, 31);
        assert_eq!(Rate::Hz(2.0).select(&times), vec![0, 15, 30]);
        assert_eq!(Rate::All.select(&times).len(), 31);
    }

    #[test]
    fn irregular_times_keep_the_first_of_each_interval() {
        let times = [0, 100_000_000, 520_000_000, 900_000_000, 1_010_000_000];
        assert_eq!(Rate::Hz(2.0).select(&times), vec![0, 2, 4]);
        assert!(Rate::Hz(2.0).select(&[]).is_empty());
    }

    #[test]
    fn rates_parse_from_numbers_and_all() {
        assert_eq!("2".parse::<Rate>(), Ok(Rate::Hz(2.0)));
        assert_eq!("ALL".parse::<Rate>(), Ok(Rate::All));
        assert!("0".parse::<Rate>().is_err());
        assert!("fast".parse::<Rate>().is_err());
    }
}
