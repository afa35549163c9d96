//! The drive: a route through the street grid of [`super::street`], straight along the roads and
//! turning at intersections on circular arcs, driven on the right-hand lane at a constant urban
//! speed. Poses are sampled by time.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::street::{BLOCK_M, LANE_OFFSET_M};
use crate::geom::{Mat3, Rigid3, Vec3};

/// Driving speed, m/s (about 29 km/h, city traffic).
pub const SPEED_M_PER_S: f64 = 8.0;
const RIGHT_TURN_RADIUS_M: f64 = 7.0;
const LEFT_TURN_RADIUS_M: f64 = 10.0;

#[derive(Clone, Copy, Debug)]
enum Piece {
    Line {
        start: [f64; 2],
        direction: [f64; 2],
        length: f64,
    },
    /// An arc about `centre` from angle `start_angle`, turning left (`turn = 1`) or right (`-1`).
    Arc {
        centre: [f64; 2],
        radius: f64,
        start_angle: f64,
        turn: f64,
    },
}

/// A route as a chain of lines and quarter arcs, parametrised by arc length.
pub struct Route {
    pieces: Vec<Piece>,
}

impl Piece {
    fn length(&self) -> f64 {
        match *self {
            Piece::Line { length, .. } => length,
            Piece::Arc { radius, .. } => radius * std::f64::consts::FRAC_PI_2,
        }
    }

    /// Position and heading (unit tangent) at arc length `s` into the piece.
    fn at(&self, s: f64) -> ([f64; 2], [f64; 2]) {
        match *self {
            Piece::Line {
                start, direction, ..
            } => (
                [start[0] + s * direction[0], start[1] + s * direction[1]],
                direction,
            ),
            Piece::Arc {
                centre,
                radius,
                start_angle,
                turn,
            } => {
                let angle = start_angle + turn * s / radius;
                let (sin, cos) = angle.sin_cos();
                (
                    [centre[0] + radius * cos, centre[1] + radius * sin],
                    [-turn * sin, turn * cos],
                )
            }
        }
    }
}

fn right_of(d: [f64; 2]) -> [f64; 2] {
    [d[1], -d[0]]
}

impl Route {
    /// A route at least `length_m` long starting eastwards just past the intersection at the
    /// origin; at each intersection it goes straight or turns, never twice the same way in a row
    /// (so it does not circle a block) and never three intersections without a turn.
    pub fn generate(length_m: f64, rng: &mut ChaCha8Rng) -> Route {
        let o = LANE_OFFSET_M;
        let mut heading = [1.0, 0.0];
        let start = [15.0, -o];
        let mut node = [BLOCK_M, 0.0];
        let mut corners: Vec<([f64; 2], f64, f64)> = Vec::new(); // (corner, radius, turn)
        let (mut last_turn, mut straight_run, mut travelled) = (0.0, 0, BLOCK_M - start[0]);
        while travelled < length_m + 2.0 * BLOCK_M {
            let r = right_of(heading);
            let choice: f64 = rng.random();
            let turn = if straight_run >= 2 || choice < 0.55 {
                if last_turn == 0.0 {
                    if choice < 0.275 { 1.0 } else { -1.0 }
                } else {
                    -last_turn
                }
            } else {
                0.0
            };
            if turn != 0.0 {
                // The corner where the incoming and outgoing lane lines cross (paper-free geometry:
                // right turns cut inside the intersection, left turns cross it).
                let along = if turn < 0.0 { -o } else { o };
                let corner = [
                    node[0] + along * heading[0] + o * r[0],
                    node[1] + along * heading[1] + o * r[1],
                ];
                let radius = if turn < 0.0 {
                    RIGHT_TURN_RADIUS_M
                } else {
                    LEFT_TURN_RADIUS_M
                };
                corners.push((corner, radius, turn));
                heading = if turn < 0.0 { r } else { [-r[0], -r[1]] };
                last_turn = turn;
                straight_run = 0;
            } else {
                straight_run += 1;
            }
            node = [
                node[0] + BLOCK_M * heading[0],
                node[1] + BLOCK_M * heading[1],
            ];
            travelled += BLOCK_M;
        }
        let end = [
            node[0] + o * right_of(heading)[0],
            node[1] + o * right_of(heading)[1],
        ];
        Route {
            pieces: fillet(start, &corners, end),
        }
    }

    pub fn length(&self) -> f64 {
        self.pieces.iter().map(Piece::length).sum()
    }

    /// Position and heading at arc length `s` (clamped to the route).
    pub fn at(&self, mut s: f64) -> ([f64; 2], [f64; 2]) {
        for piece in &self.pieces {
            if s <= piece.length() {
                return piece.at(s.max(0.0));
            }
            s -= piece.length();
        }
        let last = self.pieces.last().expect("a route has pieces");
        last.at(last.length())
    }

    /// The ego pose (x forward, y left, z up, on the ground) after `time_s` of driving.
    pub fn T_world_from_ego(&self, time_s: f64) -> Rigid3 {
        let (p, d) = self.at(time_s * SPEED_M_PER_S);
        let rotation = Mat3::new(d[0], -d[1], 0.0, d[1], d[0], 0.0, 0.0, 0.0, 1.0);
        Rigid3::new(rotation, Vec3::new(p[0], p[1], 0.0))
    }
}

/// Joins the straight lines `start → corners → end` with tangent quarter arcs.
fn fillet(start: [f64; 2], corners: &[([f64; 2], f64, f64)], end: [f64; 2]) -> Vec<Piece> {
    let mut pieces = Vec::new();
    let mut from = start;
    let direction_to = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let n = (dx * dx + dy * dy).sqrt();
        [dx / n, dy / n]
    };
    let waypoints: Vec<[f64; 2]> = corners.iter().map(|c| c.0).chain([end]).collect();
    for (k, &(corner, radius, turn)) in corners.iter().enumerate() {
        let d_in = direction_to(from, corner);
        let d_out = direction_to(corner, waypoints[k + 1]);
        let tangent_in = [corner[0] - radius * d_in[0], corner[1] - radius * d_in[1]];
        let length = ((tangent_in[0] - from[0]).powi(2) + (tangent_in[1] - from[1]).powi(2)).sqrt();
        pieces.push(Piece::Line {
            start: from,
            direction: d_in,
            length,
        });
        let to_centre = if turn > 0.0 {
            [-d_in[1], d_in[0]]
        } else {
            right_of(d_in)
        };
        let centre = [
            tangent_in[0] + radius * to_centre[0],
            tangent_in[1] + radius * to_centre[1],
        ];
        let start_angle = (tangent_in[1] - centre[1]).atan2(tangent_in[0] - centre[0]);
        pieces.push(Piece::Arc {
            centre,
            radius,
            start_angle,
            turn,
        });
        from = [corner[0] + radius * d_out[0], corner[1] + radius * d_out[1]];
    }
    let length = ((end[0] - from[0]).powi(2) + (end[1] - from[1]).powi(2)).sqrt();
    pieces.push(Piece::Line {
        start: from,
        direction: direction_to(from, end),
        length,
    });
    pieces
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn route_is_continuous_smooth_and_turns() {
        for seed in 0..10 {
            let route = Route::generate(400.0, &mut ChaCha8Rng::seed_from_u64(seed));
            assert!(route.length() >= 400.0);
            let step = 0.05;
            let (mut previous, mut previous_heading) = route.at(0.0);
            let mut turned = 0.0;
            for k in 1..(route.length() / step) as usize {
                let (p, d) = route.at(k as f64 * step);
                let moved = ((p[0] - previous[0]).powi(2) + (p[1] - previous[1]).powi(2)).sqrt();
                assert!(
                    (moved - step).abs() < 1e-6,
                    "seed {seed}: jump at s = {}",
                    k as f64 * step
                );
                let cross = previous_heading[0] * d[1] - previous_heading[1] * d[0];
                assert!(
                    cross.abs() < step / RIGHT_TURN_RADIUS_M + 1e-9,
                    "seed {seed}: heading jumps"
                );
                turned += cross.abs();
                (previous, previous_heading) = (p, d);
            }
            assert!(turned > 1.0, "seed {seed}: the route never turns");
        }
    }
}
