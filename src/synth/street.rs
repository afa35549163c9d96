//! The procedural street: a grid of city blocks `BLOCK_M` apart, roads with two lanes and parking
//! lanes, sidewalks, and on each block building façades at varying setbacks and heights, parked
//! cars, poles and trees. Each block's contents come from its own seeded generator, so the world
//! does not depend on which blocks the route happens to pass.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::world::{Material, Object, Shape};
use crate::geom::Vec3;

/// Distance between parallel road centrelines, m.
pub const BLOCK_M: f64 = 70.0;
/// Half-width of the carriageway (kerb to centreline), m.
pub const ROAD_HALF_M: f64 = 7.0;
/// Width of the sidewalk beyond the kerb, m.
pub const SIDEWALK_M: f64 = 3.0;
/// Offset of the driving lane's centre to the right of the centreline, m.
pub const LANE_OFFSET_M: f64 = 2.0;
const PARKING_OFFSET_M: f64 = 5.6;

/// What the ground is at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ground {
    Road { marking: bool },
    Kerb,
    Sidewalk { seam: bool },
    Lot,
}

/// Distance from `v` to the nearest grid line `k·BLOCK_M`.
fn to_grid_line(v: f64) -> f64 {
    (v - (v / BLOCK_M).round() * BLOCK_M).abs()
}

/// The ground at `(x, y)`.
pub fn ground_at(x: f64, y: f64) -> Ground {
    let (dx, dy) = (to_grid_line(x), to_grid_line(y));
    let to_road = dx.min(dy);
    if to_road < ROAD_HALF_M {
        // Dashed centre lines, interrupted across intersections.
        let on_x_line =
            dy < 0.12 && dx > ROAD_HALF_M + SIDEWALK_M && (x / 3.0).rem_euclid(2.0) < 1.0;
        let on_y_line =
            dx < 0.12 && dy > ROAD_HALF_M + SIDEWALK_M && (y / 3.0).rem_euclid(2.0) < 1.0;
        Ground::Road {
            marking: on_x_line || on_y_line,
        }
    } else if to_road < ROAD_HALF_M + 0.3 {
        Ground::Kerb
    } else if to_road < ROAD_HALF_M + SIDEWALK_M {
        Ground::Sidewalk {
            seam: (x / 1.5).rem_euclid(1.0) < 0.04 || (y / 1.5).rem_euclid(1.0) < 0.04,
        }
    } else {
        Ground::Lot
    }
}

const FACADE_COLOURS: [[f32; 3]; 7] = [
    [0.78, 0.70, 0.58],
    [0.62, 0.32, 0.25],
    [0.70, 0.70, 0.68],
    [0.88, 0.86, 0.80],
    [0.45, 0.52, 0.60],
    [0.80, 0.62, 0.42],
    [0.55, 0.50, 0.45],
];
const CAR_COLOURS: [[f32; 3]; 6] = [
    [0.75, 0.10, 0.10],
    [0.10, 0.20, 0.55],
    [0.85, 0.85, 0.85],
    [0.08, 0.08, 0.08],
    [0.45, 0.47, 0.50],
    [0.85, 0.70, 0.15],
];

/// The objects of block `(i, j)`, the block whose south-west road crossing is `(i, j)·BLOCK_M`.
/// The block owns its four façade rows and the kerbside of the four roads around it.
pub fn block_objects(seed: u64, i: i64, j: i64) -> Vec<Object> {
    let mixed = seed
        ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    let mut rng = ChaCha8Rng::seed_from_u64(mixed);
    let inner = ROAD_HALF_M + SIDEWALK_M;
    let (x0, y0) = (i as f64 * BLOCK_M, j as f64 * BLOCK_M);
    let mut objects = Vec::new();
    // Each side of the block in local coordinates: an origin on the road centreline, the direction
    // along the road, and the direction from the road into the block.
    let sides = [
        ([x0, y0], [1.0, 0.0], [0.0, 1.0]),
        ([x0 + BLOCK_M, y0], [0.0, 1.0], [-1.0, 0.0]),
        ([x0 + BLOCK_M, y0 + BLOCK_M], [-1.0, 0.0], [0.0, -1.0]),
        ([x0, y0 + BLOCK_M], [0.0, -1.0], [1.0, 0.0]),
    ];
    for (origin, along, into) in sides {
        let place = |a: f64, b: f64| {
            [
                origin[0] + a * along[0] + b * into[0],
                origin[1] + a * along[1] + b * into[1],
            ]
        };
        let cuboid = |a0: f64, a1: f64, b0: f64, b1: f64, z0: f64, z1: f64| {
            let (p, q) = (place(a0, b0), place(a1, b1));
            Shape::Cuboid {
                min: Vec3::new(p[0].min(q[0]), p[1].min(q[1]), z0),
                max: Vec3::new(p[0].max(q[0]), p[1].max(q[1]), z1),
            }
        };
        // Façades along the block edge.
        let mut a = inner;
        while a < BLOCK_M - inner - 4.0 {
            let width = rng.random_range(8.0..18.0f64).min(BLOCK_M - inner - a);
            let setback = rng.random_range(0.0..3.5);
            let depth = rng.random_range(10.0..18.0);
            let height = rng.random_range(6.0..28.0);
            let material = Material::Facade {
                colour: FACADE_COLOURS[rng.random_range(0..FACADE_COLOURS.len())],
                bay_m: rng.random_range(2.2..3.6),
                storey_m: rng.random_range(2.9..3.6),
            };
            objects.push(Object {
                shape: cuboid(
                    a,
                    a + width,
                    inner + setback,
                    inner + setback + depth,
                    0.0,
                    height,
                ),
                material,
            });
            a += width + rng.random_range(0.0..2.5);
        }
        // Parked cars in the parking lane, away from the intersections.
        let mut a = 14.0;
        while a < BLOCK_M - 18.5 {
            let length = rng.random_range(4.0..4.9);
            if rng.random_bool(0.6) {
                let colour = CAR_COLOURS[rng.random_range(0..CAR_COLOURS.len())];
                let b = PARKING_OFFSET_M + rng.random_range(-0.2..0.2);
                objects.push(Object {
                    shape: cuboid(a, a + length, b - 0.9, b + 0.9, 0.3, 1.05),
                    material: Material::CarPaint(colour),
                });
                objects.push(Object {
                    shape: cuboid(
                        a + 0.25 * length,
                        a + 0.8 * length,
                        b - 0.75,
                        b + 0.75,
                        1.05,
                        1.5,
                    ),
                    material: Material::CarGlass,
                });
            }
            a += length + rng.random_range(1.0..6.0);
        }
        // Street lights and trees on the sidewalk.
        let mut a = inner + rng.random_range(0.0..6.0);
        while a < BLOCK_M - inner {
            let [x, y] = place(a, ROAD_HALF_M + 0.8);
            if rng.random_bool(0.5) {
                let z_max = rng.random_range(5.5..8.0);
                objects.push(Object {
                    shape: Shape::Cylinder {
                        x,
                        y,
                        radius: 0.12,
                        z_min: 0.0,
                        z_max,
                    },
                    material: Material::Metal,
                });
            } else {
                let trunk = rng.random_range(2.2..3.4);
                let crown = rng.random_range(1.6..2.6);
                objects.push(Object {
                    shape: Shape::Cylinder {
                        x,
                        y,
                        radius: 0.2,
                        z_min: 0.0,
                        z_max: trunk + 0.5,
                    },
                    material: Material::Bark,
                });
                objects.push(Object {
                    shape: Shape::Sphere {
                        centre: Vec3::new(x, y, trunk + 0.8 * crown),
                        radius: crown,
                    },
                    material: Material::Leaves,
                });
            }
            a += rng.random_range(9.0..16.0);
        }
    }
    objects
}

/// Every block whose contents can be seen from within `range_m` of one of `points`.
pub fn blocks_near(points: &[[f64; 2]], range_m: f64) -> Vec<(i64, i64)> {
    let mut blocks = std::collections::BTreeSet::new();
    let reach = ((range_m / BLOCK_M).ceil() as i64) + 1;
    for p in points {
        let (ci, cj) = (
            (p[0] / BLOCK_M).floor() as i64,
            (p[1] / BLOCK_M).floor() as i64,
        );
        for i in ci - reach..=ci + reach {
            for j in cj - reach..=cj + reach {
                let nearest_x = p[0].clamp(i as f64 * BLOCK_M, (i + 1) as f64 * BLOCK_M);
                let nearest_y = p[1].clamp(j as f64 * BLOCK_M, (j + 1) as f64 * BLOCK_M);
                if (nearest_x - p[0]).hypot(nearest_y - p[1]) <= range_m {
                    blocks.insert((i, j));
                }
            }
        }
    }
    blocks.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::route::Route;

    #[test]
    fn the_driving_lane_is_road_and_free_of_objects() {
        let route = Route::generate(500.0, &mut ChaCha8Rng::seed_from_u64(3));
        let points: Vec<[f64; 2]> = (0..500).map(|k| route.at(k as f64).0).collect();
        let objects: Vec<Object> = blocks_near(&points, 60.0)
            .into_iter()
            .flat_map(|(i, j)| block_objects(3, i, j))
            .collect();
        assert!(objects.len() > 100);
        for p in &points {
            assert!(
                matches!(ground_at(p[0], p[1]), Ground::Road { .. }),
                "route leaves the road at {p:?}"
            );
            for object in &objects {
                let clear = match object.shape {
                    Shape::Cuboid { min, max } => {
                        p[0] < min.x - 1.0
                            || p[0] > max.x + 1.0
                            || p[1] < min.y - 1.0
                            || p[1] > max.y + 1.0
                    }
                    Shape::Cylinder { x, y, radius, .. } => {
                        (p[0] - x).hypot(p[1] - y) > radius + 1.0
                    }
                    Shape::Sphere { centre, radius, .. } => {
                        (p[0] - centre.x).hypot(p[1] - centre.y) > radius.min(2.0)
                    }
                };
                assert!(clear, "object {object:?} is on the route at {p:?}");
            }
        }
    }
}
