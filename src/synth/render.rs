//! Ray casting the world into the cameras (RGB and z-depth) and a spinning LiDAR (points in the ego
//! frame). Surfaces are textured procedurally from their position, so images have structure; a
//! fixed sun gives Lambertian shading.

use rayon::prelude::*;

use super::street::{Ground, ground_at};
use super::world::{Hit, Material, Ray, Surface, World};
use crate::geom::{Rigid3, Vec3};
use crate::scene::Camera;

/// Rays start this far from their origin, m (the sensor's own housing).
const NEAR_M: f64 = 0.05;

/// A rendered image: RGB bytes row-major and z-depth in metres (0 = sky).
pub struct Rendering {
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
}

/// Renders `camera` at `T_world_from_camera`: pixel `(u, v)` (integer = pixel centre) looks along
/// `((u − cx)/fx, (v − cy)/fy, 1)` in the camera frame, so the hit distance along it is z-depth.
pub fn render(world: &World, camera: &Camera, T_world_from_camera: &Rigid3) -> Rendering {
    let (width, height) = (camera.width as usize, camera.height as usize);
    let k = camera.intrinsics;
    let mut rgb = vec![0u8; width * height * 3];
    let mut depth_m = vec![0f32; width * height];
    rgb.par_chunks_mut(width * 3)
        .zip(depth_m.par_chunks_mut(width))
        .enumerate()
        .for_each(|(v, (rgb_row, depth_row))| {
            for u in 0..width {
                let in_camera = Vec3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let ray = Ray {
                    origin: T_world_from_camera.translation,
                    direction: T_world_from_camera.transform_vector(&in_camera),
                };
                let (colour, depth) = match world.intersect(&ray, NEAR_M) {
                    Some(hit) => (shade(world, &ray, &hit), hit.t as f32),
                    None => (sky(&ray.direction), 0.0),
                };
                rgb_row[3 * u..3 * u + 3]
                    .copy_from_slice(&colour.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
                depth_row[u] = depth;
            }
        });
    Rendering { rgb, depth_m }
}

/// A spinning multi-beam LiDAR: `beams` rows of inclinations from `max_deg` down to `min_deg`,
/// `azimuths` columns per turn, range limit `range_m`.
pub struct LidarModel {
    pub T_ego_from_lidar: Rigid3,
    pub beams: usize,
    pub max_inclination_deg: f64,
    pub min_inclination_deg: f64,
    pub azimuths: usize,
    pub range_m: f64,
}

impl LidarModel {
    /// A 64-beam roof LiDAR like Waymo's TOP laser (+2.4° to −17.6°, 75 m).
    pub fn roof_64() -> Self {
        LidarModel {
            T_ego_from_lidar: Rigid3::new(
                crate::geom::Mat3::identity(),
                Vec3::new(1.43, 0.0, 2.18),
            ),
            beams: 64,
            max_inclination_deg: 2.4,
            min_inclination_deg: -17.6,
            azimuths: 1024,
            range_m: 75.0,
        }
    }

    /// One instantaneous sweep at `T_world_from_ego`: records `x y z intensity` (f32), the points
    /// in the ego frame, in beam-major order.
    pub fn sweep(&self, world: &World, T_world_from_ego: &Rigid3) -> Vec<f32> {
        let T_world_from_lidar = *T_world_from_ego * self.T_ego_from_lidar;
        (0..self.beams)
            .into_par_iter()
            .flat_map_iter(|beam| {
                let fraction = beam as f64 / (self.beams - 1) as f64;
                let inclination = (self.max_inclination_deg
                    + fraction * (self.min_inclination_deg - self.max_inclination_deg))
                    .to_radians();
                (0..self.azimuths).filter_map(move |column| {
                    let azimuth = std::f64::consts::TAU * column as f64 / self.azimuths as f64;
                    let in_lidar = Vec3::new(
                        inclination.cos() * azimuth.cos(),
                        inclination.cos() * azimuth.sin(),
                        inclination.sin(),
                    );
                    let ray = Ray {
                        origin: T_world_from_lidar.translation,
                        direction: T_world_from_lidar.transform_vector(&in_lidar),
                    };
                    let hit = world
                        .intersect(&ray, NEAR_M)
                        .filter(|h| h.t <= self.range_m)?;
                    let point = self.T_ego_from_lidar.transform_point(&(hit.t * in_lidar));
                    let intensity =
                        reflectivity(world, &hit) * hit.normal.dot(&ray.direction).abs() as f32;
                    Some([point.x as f32, point.y as f32, point.z as f32, intensity])
                })
            })
            .flatten_iter()
            .collect()
    }
}

fn sun() -> Vec3 {
    Vec3::new(0.45, 0.3, 0.84).normalize()
}

fn sky(direction: &Vec3) -> [f32; 3] {
    let elevation = (direction.z / direction.norm()).max(0.0) as f32;
    let horizon = [0.70, 0.80, 0.92];
    let zenith = [0.28, 0.48, 0.82];
    std::array::from_fn(|c| horizon[c] + (zenith[c] - horizon[c]) * elevation.sqrt())
}

fn shade(world: &World, ray: &Ray, hit: &Hit) -> [f32; 3] {
    let point = ray.origin + hit.t * ray.direction;
    let albedo = albedo(world, hit, &point);
    let lambert = hit.normal.dot(&sun()).max(0.0) as f32;
    let light = 0.45 + 0.55 * lambert;
    let texture = 0.88 + 0.16 * value_noise(&point, 0.25, 1) + 0.08 * value_noise(&point, 1.3, 2);
    albedo.map(|c| c * light * texture)
}

fn albedo(world: &World, hit: &Hit, point: &Vec3) -> [f32; 3] {
    let object = match hit.surface {
        Surface::Ground => {
            return match ground_at(point.x, point.y) {
                Ground::Road { marking: true } => [0.92, 0.92, 0.88],
                Ground::Road { marking: false } => [0.30, 0.30, 0.32],
                Ground::Kerb => [0.62, 0.62, 0.60],
                Ground::Sidewalk { seam: true } => [0.45, 0.44, 0.42],
                Ground::Sidewalk { seam: false } => [0.68, 0.66, 0.62],
                Ground::Lot => [0.42, 0.50, 0.30],
            };
        }
        Surface::Object(i) => &world.objects[i as usize],
    };
    match object.material {
        Material::Facade {
            colour,
            bay_m,
            storey_m,
        } => {
            if hit.normal.z > 0.5 {
                return [0.35, 0.33, 0.33];
            }
            let along = if hit.normal.x.abs() > 0.5 {
                point.y
            } else {
                point.x
            };
            let in_bay = (along / bay_m).rem_euclid(1.0);
            let ground_floor = point.z < 3.2;
            let in_storey = ((point.z - 3.2) / storey_m).rem_euclid(1.0);
            let window = if ground_floor {
                (0.1..0.9).contains(&in_bay) && point.z > 0.4 && point.z < 2.6
            } else {
                (0.25..0.75).contains(&in_bay) && (0.3..0.78).contains(&in_storey)
            };
            if window {
                [0.16, 0.20, 0.27]
            } else if ground_floor {
                colour.map(|c| c * 0.7)
            } else {
                colour
            }
        }
        Material::CarPaint(colour) => colour,
        Material::CarGlass => [0.12, 0.14, 0.17],
        Material::Metal => [0.50, 0.52, 0.55],
        Material::Bark => [0.36, 0.25, 0.16],
        Material::Leaves => [0.20, 0.42, 0.16],
    }
}

/// LiDAR reflectivity of the surface hit, in [0, 1].
fn reflectivity(world: &World, hit: &Hit) -> f32 {
    match hit.surface {
        Surface::Ground => 0.15,
        Surface::Object(i) => match world.objects[i as usize].material {
            Material::Facade { .. } => 0.4,
            Material::CarPaint(_) => 0.7,
            Material::CarGlass => 0.1,
            Material::Metal => 0.8,
            Material::Bark => 0.3,
            Material::Leaves => 0.25,
        },
    }
}

/// Blocky value noise in [0, 1): a hash of the lattice cell of `point` at `cell_m`.
fn value_noise(point: &Vec3, cell_m: f64, salt: u64) -> f32 {
    let cell = point.map(|c| (c / cell_m).floor() as i64);
    let mut h = salt.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for c in cell.iter() {
        h = (h ^ (*c as u64)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
    }
    (h >> 40) as f32 / (1u64 << 24) as f32
}
