//! The synthetic world: a ground plane and box, cylinder and sphere primitives in a bounding-volume
//! hierarchy, with the closest-hit ray query the cameras and the LiDAR share. World coordinates are
//! metres, z up, the ground at z = 0.

use crate::geom::Vec3;

/// A ray `origin + t·direction`; `direction` need not be unit length, so `t` is in its units
/// (camera rays with a unit z component in the camera frame give `t` = z-depth).
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub origin: Vec3,
    pub direction: Vec3,
}

#[derive(Clone, Copy, Debug)]
pub enum Shape {
    /// Axis-aligned box.
    Cuboid {
        min: Vec3,
        max: Vec3,
    },
    /// Vertical cylinder (side surface only: its ends are never seen from the street).
    Cylinder {
        x: f64,
        y: f64,
        radius: f64,
        z_min: f64,
        z_max: f64,
    },
    Sphere {
        centre: Vec3,
        radius: f64,
    },
}

/// What a surface looks like; colours are linear RGB in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// A building: base colour, window bay width and storey height in metres.
    Facade {
        colour: [f32; 3],
        bay_m: f64,
        storey_m: f64,
    },
    CarPaint([f32; 3]),
    CarGlass,
    Metal,
    Bark,
    Leaves,
}

#[derive(Clone, Copy, Debug)]
pub struct Object {
    pub shape: Shape,
    pub material: Material,
}

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surface {
    Ground,
    Object(u32),
}

#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    /// Unit normal facing the ray.
    pub normal: Vec3,
    pub surface: Surface,
}

/// The ground plane and the objects, with their hierarchy.
pub struct World {
    pub objects: Vec<Object>,
    nodes: Vec<Node>,
    order: Vec<u32>,
    /// Ground hits farther than this (along a unit ray) count as sky.
    pub ground_range_m: f64,
}

#[derive(Clone, Copy, Debug)]
struct Bounds {
    min: Vec3,
    max: Vec3,
}

#[derive(Clone, Copy, Debug)]
enum Node {
    Leaf {
        bounds: Bounds,
        start: u32,
        count: u32,
    },
    Inner {
        bounds: Bounds,
        left: u32,
        right: u32,
    },
}

const LEAF_SIZE: usize = 4;

impl World {
    pub fn new(objects: Vec<Object>, ground_range_m: f64) -> Self {
        let mut world = World {
            nodes: Vec::new(),
            order: (0..objects.len() as u32).collect(),
            objects,
            ground_range_m,
        };
        if !world.objects.is_empty() {
            let bounds: Vec<Bounds> = world
                .objects
                .iter()
                .map(|o| shape_bounds(&o.shape))
                .collect();
            let mut order = std::mem::take(&mut world.order);
            world.build(&bounds, &mut order, 0);
            world.order = order;
        }
        world
    }

    /// Builds the subtree over `order[..]` (whose first element sits at `offset` in the full
    /// order) by median splits along the widest axis of the centres; returns the node's index.
    fn build(&mut self, bounds: &[Bounds], order: &mut [u32], offset: usize) -> u32 {
        let node_bounds = order
            .iter()
            .map(|&i| bounds[i as usize])
            .reduce(union)
            .expect("non-empty");
        let index = self.nodes.len() as u32;
        if order.len() <= LEAF_SIZE {
            self.nodes.push(Node::Leaf {
                bounds: node_bounds,
                start: offset as u32,
                count: order.len() as u32,
            });
            return index;
        }
        let centre = |i: u32| (bounds[i as usize].min + bounds[i as usize].max) / 2.0;
        let (lo, hi) = order.iter().fold(
            (Vec3::repeat(f64::MAX), Vec3::repeat(f64::MIN)),
            |(lo, hi), &i| (lo.inf(&centre(i)), hi.sup(&centre(i))),
        );
        let axis = (hi - lo).imax();
        let middle = order.len() / 2;
        order.select_nth_unstable_by(middle, |&a, &b| {
            centre(a)[axis].total_cmp(&centre(b)[axis]).then(a.cmp(&b))
        });
        self.nodes.push(Node::Leaf {
            bounds: node_bounds,
            start: 0,
            count: 0,
        });
        let (left_half, right_half) = order.split_at_mut(middle);
        let left = self.build(bounds, left_half, offset);
        let right = self.build(bounds, right_half, offset + middle);
        self.nodes[index as usize] = Node::Inner {
            bounds: node_bounds,
            left,
            right,
        };
        index
    }

    /// The closest hit with `t` in `(t_min, ∞)`, ground included.
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<Hit> {
        let mut best = self.intersect_ground(ray, t_min);
        if self.nodes.is_empty() {
            return best;
        }
        let inverse = Vec3::new(
            1.0 / ray.direction.x,
            1.0 / ray.direction.y,
            1.0 / ray.direction.z,
        );
        let mut stack = vec![0u32];
        while let Some(n) = stack.pop() {
            let t_max = best.map_or(f64::INFINITY, |h| h.t);
            match self.nodes[n as usize] {
                Node::Inner {
                    bounds,
                    left,
                    right,
                } => {
                    if slab(&bounds, ray, &inverse, t_min, t_max).is_some() {
                        stack.push(left);
                        stack.push(right);
                    }
                }
                Node::Leaf {
                    bounds,
                    start,
                    count,
                } => {
                    if slab(&bounds, ray, &inverse, t_min, t_max).is_none() {
                        continue;
                    }
                    for &object in &self.order[start as usize..(start + count) as usize] {
                        let limit = best.map_or(f64::INFINITY, |h| h.t);
                        if let Some((t, normal)) = intersect_shape(
                            &self.objects[object as usize].shape,
                            ray,
                            &inverse,
                            t_min,
                            limit,
                        ) {
                            best = Some(Hit {
                                t,
                                normal,
                                surface: Surface::Object(object),
                            });
                        }
                    }
                }
            }
        }
        best
    }

    fn intersect_ground(&self, ray: &Ray, t_min: f64) -> Option<Hit> {
        if ray.direction.z >= 0.0 || ray.origin.z <= 0.0 {
            return None;
        }
        let t = -ray.origin.z / ray.direction.z;
        let within_range = t * ray.direction.norm() <= self.ground_range_m;
        (t > t_min && within_range).then(|| Hit {
            t,
            normal: Vec3::z(),
            surface: Surface::Ground,
        })
    }
}

fn union(a: Bounds, b: Bounds) -> Bounds {
    Bounds {
        min: a.min.inf(&b.min),
        max: a.max.sup(&b.max),
    }
}

fn shape_bounds(shape: &Shape) -> Bounds {
    match *shape {
        Shape::Cuboid { min, max } => Bounds { min, max },
        Shape::Cylinder {
            x,
            y,
            radius,
            z_min,
            z_max,
        } => Bounds {
            min: Vec3::new(x - radius, y - radius, z_min),
            max: Vec3::new(x + radius, y + radius, z_max),
        },
        Shape::Sphere { centre, radius } => Bounds {
            min: centre.add_scalar(-radius),
            max: centre.add_scalar(radius),
        },
    }
}

/// Entry distance and entry axis of the ray into the box, if it enters within `(t_min, t_max)`.
fn slab(
    bounds: &Bounds,
    ray: &Ray,
    inverse: &Vec3,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, usize)> {
    let (mut near, mut far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
    for a in 0..3 {
        let t0 = (bounds.min[a] - ray.origin[a]) * inverse[a];
        let t1 = (bounds.max[a] - ray.origin[a]) * inverse[a];
        let (lo, hi) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
        if lo > near {
            near = lo;
            axis = a;
        }
        far = far.min(hi);
    }
    (near <= far && far > t_min && near < t_max).then_some((near.max(t_min), axis))
}

fn intersect_shape(
    shape: &Shape,
    ray: &Ray,
    inverse: &Vec3,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, Vec3)> {
    let found = match *shape {
        Shape::Cuboid { min, max } => {
            let (t, axis) = slab(&Bounds { min, max }, ray, inverse, t_min, t_max)?;
            let mut normal = Vec3::zeros();
            normal[axis] = -ray.direction[axis].signum();
            (t, normal)
        }
        Shape::Cylinder {
            x,
            y,
            radius,
            z_min,
            z_max,
        } => {
            let (ox, oy) = (ray.origin.x - x, ray.origin.y - y);
            let (dx, dy) = (ray.direction.x, ray.direction.y);
            let t = nearest_root(
                dx * dx + dy * dy,
                2.0 * (ox * dx + oy * dy),
                ox * ox + oy * oy - radius * radius,
                t_min,
            )?;
            let z = ray.origin.z + t * ray.direction.z;
            if !(z_min..=z_max).contains(&z) {
                return None;
            }
            (t, Vec3::new(ox + t * dx, oy + t * dy, 0.0) / radius)
        }
        Shape::Sphere { centre, radius } => {
            let o = ray.origin - centre;
            let d = ray.direction;
            let t = nearest_root(
                d.norm_squared(),
                2.0 * o.dot(&d),
                o.norm_squared() - radius * radius,
                t_min,
            )?;
            (t, (o + t * d) / radius)
        }
    };
    (found.0 < t_max).then_some(found)
}

/// The smallest root of `a t² + b t + c` above `t_min`.
fn nearest_root(a: f64, b: f64, c: f64, t_min: f64) -> Option<f64> {
    if a <= 0.0 {
        return None;
    }
    let discriminant = b * b - 4.0 * a * c;
    if discriminant < 0.0 {
        return None;
    }
    let root = discriminant.sqrt();
    [(-b - root) / (2.0 * a), (-b + root) / (2.0 * a)]
        .into_iter()
        .find(|&t| t > t_min)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(origin: [f64; 3], direction: [f64; 3]) -> Ray {
        Ray {
            origin: Vec3::from(origin),
            direction: Vec3::from(direction),
        }
    }

    #[test]
    fn hierarchy_finds_the_same_closest_hit_as_brute_force() {
        let mut objects = Vec::new();
        for i in 0..60 {
            let f = i as f64;
            let shape = match i % 3 {
                0 => Shape::Cuboid {
                    min: Vec3::new(f, (f * 0.7).sin() * 5.0, 0.0),
                    max: Vec3::new(f + 0.8, (f * 0.7).sin() * 5.0 + 1.0, 2.0 + f % 5.0),
                },
                1 => Shape::Cylinder {
                    x: f,
                    y: (f * 1.3).cos() * 4.0,
                    radius: 0.3,
                    z_min: 0.0,
                    z_max: 4.0,
                },
                _ => Shape::Sphere {
                    centre: Vec3::new(f, (f * 0.4).sin() * 3.0, 3.0),
                    radius: 0.9,
                },
            };
            objects.push(Object {
                shape,
                material: Material::Metal,
            });
        }
        let world = World::new(objects.clone(), 1e9);
        let inverse = |d: &Vec3| Vec3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        for k in 0..500 {
            let a = k as f64 * 0.0123;
            let r = ray(
                [-5.0 + (k % 7) as f64 * 10.0, -8.0, 1.5],
                [a.cos(), 1.0, (a * 3.0).sin() * 0.3],
            );
            let brute = objects
                .iter()
                .filter_map(|o| {
                    intersect_shape(&o.shape, &r, &inverse(&r.direction), 1e-9, f64::INFINITY)
                })
                .map(|(t, _)| t)
                .chain(world.intersect_ground(&r, 1e-9).map(|h| h.t))
                .fold(f64::INFINITY, f64::min);
            let found = world.intersect(&r, 1e-9).map_or(f64::INFINITY, |h| h.t);
            assert_eq!(found, brute, "ray {k}");
        }
    }

    #[test]
    fn primitives_report_distance_and_normal() {
        let world = World::new(
            vec![Object {
                shape: Shape::Cuboid {
                    min: Vec3::new(5.0, -1.0, 0.0),
                    max: Vec3::new(6.0, 1.0, 3.0),
                },
                material: Material::Metal,
            }],
            100.0,
        );
        let hit = world
            .intersect(&ray([0.0, 0.0, 1.0], [2.0, 0.0, 0.0]), 0.0)
            .unwrap();
        assert!((hit.t - 2.5).abs() < 1e-12);
        assert_eq!(hit.normal, Vec3::new(-1.0, 0.0, 0.0));
        let ground = world
            .intersect(&ray([0.0, 0.0, 2.0], [0.0, 1.0, -1.0]), 0.0)
            .unwrap();
        assert_eq!(ground.surface, Surface::Ground);
        assert!((ground.t - 2.0).abs() < 1e-12);
        assert!(
            world
                .intersect(&ray([0.0, 0.0, 2.0], [0.0, 1000.0, -1.0]), 0.0)
                .is_none(),
            "beyond the ground range is sky"
        );
    }
}
