//! Rigid (SE(3)) and similarity (Sim(3)) transforms. A value named `T_b_from_a` maps points
//! expressed in frame `a` to frame `b`: `p_b = T_b_from_a · p_a`; composition reads right to left,
//! `T_c_from_a = T_c_from_b * T_b_from_a`.

use std::ops::Mul;

use super::{Mat3, Mat4, Rows4, Vec3};

/// A rigid transform `p_to = rotation · p_from + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid3 {
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self {
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }
    }

    pub fn new(rotation: Mat3, translation: Vec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// The top-left 3×3 block and the last column of a homogeneous matrix, taken as they are (the
    /// caller checks rigidity where the matrix comes from input, see [`super::is_rotation`]).
    pub fn from_matrix(m: &Mat4) -> Self {
        Self {
            rotation: m.fixed_view::<3, 3>(0, 0).into(),
            translation: m.fixed_view::<3, 1>(0, 3).into(),
        }
    }

    pub fn to_matrix(&self) -> Mat4 {
        let mut m = Mat4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// From a row-major 4×4 as stored in files.
    pub fn from_rows(rows: &Rows4) -> Self {
        Self::from_matrix(&Mat4::from_fn(|r, c| rows[r][c]))
    }

    /// To a row-major 4×4 as stored in files.
    pub fn to_rows(&self) -> Rows4 {
        let m = self.to_matrix();
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
    }

    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.transpose();
        Self {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    pub fn transform_point(&self, point: &Vec3) -> Vec3 {
        self.rotation * point + self.translation
    }

    pub fn transform_vector(&self, vector: &Vec3) -> Vec3 {
        self.rotation * vector
    }

    /// The mean of `transforms`: their chordal L2 mean rotation and mean translation (paper
    /// §3.2, eq. 2); `None` for none.
    pub fn mean(transforms: &[Rigid3]) -> Option<Rigid3> {
        let rotations: Vec<Mat3> = transforms.iter().map(|T| T.rotation).collect();
        let rotation = super::chordal_mean(&rotations)?;
        let translation =
            transforms.iter().map(|T| T.translation).sum::<Vec3>() / transforms.len() as f64;
        Some(Rigid3::new(rotation, translation))
    }
}

impl Mul for Rigid3 {
    type Output = Rigid3;
    fn mul(self, rhs: Rigid3) -> Rigid3 {
        Rigid3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

/// A similarity `p_to = scale · rotation · p_from + translation`, scale > 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Sim3 {
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }
    }

    pub fn from_rigid(rigid: &Rigid3) -> Self {
        Self {
            scale: 1.0,
            rotation: rigid.rotation,
            translation: rigid.translation,
        }
    }

    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.transpose();
        let scale = 1.0 / self.scale;
        Self {
            scale,
            rotation,
            translation: -(scale * (rotation * self.translation)),
        }
    }

    pub fn transform_point(&self, point: &Vec3) -> Vec3 {
        self.scale * (self.rotation * point) + self.translation
    }

    /// A camera pose `T_from_camera` carried into this similarity's target frame: the rotation is
    /// composed and the camera centre mapped, so the result is rigid again (`T_to_from_camera`).
    pub fn transform_pose(&self, T_from_camera: &Rigid3) -> Rigid3 {
        Rigid3 {
            rotation: self.rotation * T_from_camera.rotation,
            translation: self.transform_point(&T_from_camera.translation),
        }
    }

    pub fn to_matrix(&self) -> Mat4 {
        let mut m = Rigid3::new(self.scale * self.rotation, self.translation).to_matrix();
        m[(3, 3)] = 1.0;
        m
    }
}

impl Mul for Sim3 {
    type Output = Sim3;
    fn mul(self, rhs: Sim3) -> Sim3 {
        Sim3 {
            scale: self.scale * rhs.scale,
            rotation: self.rotation * rhs.rotation,
            translation: self.scale * (self.rotation * rhs.translation) + self.translation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    #[test]
    fn inverse_composes_to_identity() {
        let mut rng = rng(1);
        for _ in 0..20 {
            let T = Rigid3::new(random_rotation(&mut rng), random_vector(&mut rng, 10.0));
            let I = T * T.inverse();
            assert!((I.to_matrix() - Mat4::identity()).abs().max() < 1e-12);
            let S = Sim3 {
                scale: 2.5,
                rotation: T.rotation,
                translation: T.translation,
            };
            assert!(
                ((S * S.inverse()).to_matrix() - Mat4::identity())
                    .abs()
                    .max()
                    < 1e-12
            );
        }
    }

    #[test]
    fn matrix_and_rows_round_trip() {
        let mut rng = rng(2);
        let T = Rigid3::new(random_rotation(&mut rng), random_vector(&mut rng, 3.0));
        assert_eq!(Rigid3::from_rows(&T.to_rows()), T);
        assert_eq!(T.to_rows()[3], [0.0, 0.0, 0.0, 1.0]);
        let p = random_vector(&mut rng, 1.0);
        let homogeneous = T.to_matrix() * p.push(1.0);
        assert!((homogeneous.xyz() - T.transform_point(&p)).norm() < 1e-12);
    }

    #[test]
    fn similarity_composition_matches_point_mapping() {
        let mut rng = rng(3);
        let a = Sim3 {
            scale: 0.7,
            rotation: random_rotation(&mut rng),
            translation: random_vector(&mut rng, 2.0),
        };
        let b = Sim3 {
            scale: 1.9,
            rotation: random_rotation(&mut rng),
            translation: random_vector(&mut rng, 2.0),
        };
        let p = random_vector(&mut rng, 5.0);
        assert!(
            ((a * b).transform_point(&p) - a.transform_point(&b.transform_point(&p))).norm()
                < 1e-12
        );
    }
}
