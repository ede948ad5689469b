//! Exact interpenetration tests of posed objects through their convex hulls (parry3d).
//!
//! A [`HullSet`] holds the convex hull of every model (computed once); [`HullSet::intersecting_pairs`]
//! reports which instances `(mesh_id, R, t)` overlap. The test is exact for the hulls (GJK on
//! the convex polyhedra, touching counts as overlap) and conservative for the models: two models
//! whose hulls are disjoint cannot interpenetrate. Used by `sempose synth` to place objects
//! without interpenetration.

use crate::error::{check_finite, GeomError, Result};
use crate::rotation::{check_rotation, RIGID_ROTATION_TOL};
use parry3d_f64::math::{Isometry, Point};
use parry3d_f64::na::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query;
use parry3d_f64::shape::ConvexPolyhedron;

/// Convex hulls of a list of models (mm).
#[derive(Clone)]
pub struct HullSet {
    hulls: Vec<ConvexPolyhedron>,
    /// Radius of the bounding sphere of each hull about the model origin (quick rejection).
    radii: Vec<f64>,
}

impl std::fmt::Debug for HullSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HullSet")
            .field("len", &self.hulls.len())
            .finish()
    }
}

impl HullSet {
    /// Builds the hull of every point set (`points[i]` row-major `(P, 3)` mm, P ≥ 4 and not all
    /// on one plane). `names[i]` labels set `i` in errors.
    pub fn new(points: &[&[f64]], names: &[String]) -> Result<Self> {
        let mut hulls = Vec::with_capacity(points.len());
        let mut radii = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            let name = names.get(i).map(String::as_str).unwrap_or("points");
            if p.len() % 3 != 0 {
                return Err(GeomError::shape(name, "(P, 3)", &[p.len()]));
            }
            check_finite(name, p)?;
            let pts: Vec<Point<f64>> = p
                .chunks_exact(3)
                .map(|c| Point::new(c[0], c[1], c[2]))
                .collect();
            if pts.len() < 4 {
                return Err(GeomError::invalid(
                    name,
                    format!("a convex hull needs at least 4 points, got {}", pts.len()),
                ));
            }
            // a flat (or collinear) point set has no volume: parry would build a degenerate hull
            let n = pts.len() as f64;
            let mean = pts.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / n;
            let cov = pts.iter().fold(Matrix3::zeros(), |a, q| {
                let d = q.coords - mean;
                a + d * d.transpose()
            }) / n;
            let eig = cov.symmetric_eigenvalues();
            if !(eig.min() > 1e-12 * eig.max()) {
                return Err(GeomError::invalid(
                    name,
                    "no 3D convex hull (points coincide or lie on one plane)",
                ));
            }
            let hull = ConvexPolyhedron::from_convex_hull(&pts).ok_or_else(|| {
                GeomError::invalid(
                    name,
                    "no 3D convex hull (points coincide or lie on one plane)",
                )
            })?;
            let r = hull
                .points()
                .iter()
                .map(|q| q.coords.norm())
                .fold(0.0_f64, f64::max);
            hulls.push(hull);
            radii.push(r);
        }
        Ok(HullSet { hulls, radii })
    }

    pub fn len(&self) -> usize {
        self.hulls.len()
    }

    pub fn is_empty(&self) -> bool {
        self.hulls.is_empty()
    }

    /// Number of vertices of each hull.
    pub fn num_vertices(&self) -> Vec<usize> {
        self.hulls.iter().map(|h| h.points().len()).collect()
    }

    /// Pairs `(i, j)`, `i < j`, of instances whose hulls overlap (or touch), sorted. Instance `k`
    /// is hull `mesh_ids[k]` posed by `rot[k]` (`R`) (row-major 3×3, a rotation) and `t[k]` (mm):
    /// `x = R x_model + t`. With `only = Some(k)`, just the pairs that contain `k`.
    pub fn intersecting_pairs(
        &self,
        mesh_ids: &[i64],
        rot: &[f64],
        t: &[f64],
        only: Option<usize>,
    ) -> Result<Vec<(usize, usize)>> {
        let n = mesh_ids.len();
        if rot.len() != 9 * n {
            return Err(GeomError::shape("R", format!("({n}, 3, 3)"), &[rot.len()]));
        }
        if t.len() != 3 * n {
            return Err(GeomError::shape("t", format!("({n}, 3)"), &[t.len()]));
        }
        check_finite("R", rot)?;
        check_finite("t", t)?;
        if let Some(k) = only {
            if k >= n {
                return Err(GeomError::invalid(
                    "only",
                    format!("index {k} is out of range for {n} instances"),
                ));
            }
        }
        let mut poses = Vec::with_capacity(n);
        let mut ids = Vec::with_capacity(n);
        for k in 0..n {
            let id = usize::try_from(mesh_ids[k])
                .ok()
                .filter(|&i| i < self.hulls.len())
                .ok_or_else(|| {
                    GeomError::invalid(
                        "mesh_ids",
                        format!(
                            "entry {k} is {}, expected 0..{}",
                            mesh_ids[k],
                            self.hulls.len()
                        ),
                    )
                })?;
            ids.push(id);
            let m = Matrix3::from_row_slice(&rot[9 * k..9 * k + 9]);
            check_rotation(&m, RIGID_ROTATION_TOL, "R", k)?;
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
            let tr = Translation3::new(t[3 * k], t[3 * k + 1], t[3 * k + 2]);
            poses.push(Isometry::from_parts(tr, rot));
        }
        let mut candidates = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                if only.is_some_and(|k| k != i && k != j) {
                    continue;
                }
                let d = (poses[i].translation.vector - poses[j].translation.vector).norm();
                if d <= self.radii[ids[i]] + self.radii[ids[j]] {
                    candidates.push((i, j));
                }
            }
        }
        // a few pairs per call in practice (synth places ≤ tens of objects): no thread pool
        let hits: Vec<Option<(usize, usize)>> = candidates
            .iter()
            .map(|&(i, j)| {
                query::intersection_test(
                    &poses[i],
                    &self.hulls[ids[i]],
                    &poses[j],
                    &self.hulls[ids[j]],
                )
                .map(|hit| hit.then_some((i, j)))
                .map_err(|_| GeomError::invalid("hulls", "unsupported shape pair"))
            })
            .collect::<Result<_>>()?;
        Ok(hits.into_iter().flatten().collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(half: f64) -> Vec<f64> {
        let mut v = Vec::new();
        for x in [-half, half] {
            for y in [-half, half] {
                for z in [-half, half] {
                    v.extend_from_slice(&[x, y, z]);
                }
            }
        }
        v
    }

    const EYE: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

    fn set() -> HullSet {
        HullSet::new(&[&cube(10.0)], &["cube".to_string()]).unwrap()
    }

    #[test]
    fn cubes_overlap_exactly_when_their_faces_cross() {
        let s = set();
        let r = [EYE, EYE].concat();
        // axis-aligned cubes of side 20: they overlap below a 20 mm centre distance
        let hit = s
            .intersecting_pairs(&[0, 0], &r, &[0.0, 0.0, 0.0, 19.9, 0.0, 0.0], None)
            .unwrap();
        assert_eq!(hit, vec![(0, 1)]);
        let miss = s
            .intersecting_pairs(&[0, 0], &r, &[0.0, 0.0, 0.0, 20.1, 0.0, 0.0], None)
            .unwrap();
        assert!(miss.is_empty());
        // rotated by 45° about z the second cube reaches 10·√2 ≈ 14.14 mm along x: they touch
        // at a centre distance of 24.14 mm, although the bounding spheres (radius 17.3 mm)
        // overlap up to 34.6 mm
        let c = std::f64::consts::FRAC_1_SQRT_2;
        let rz = [c, -c, 0.0, c, c, 0.0, 0.0, 0.0, 1.0];
        let r2 = [EYE, rz].concat();
        let at = |x: f64| {
            s.intersecting_pairs(&[0, 0], &r2, &[0.0, 0.0, 0.0, x, 0.0, 0.0], None)
                .unwrap()
        };
        assert_eq!(at(24.0), vec![(0, 1)]);
        assert!(at(24.3).is_empty());
        // `only` restricts the pairs to one instance
        let r3 = [EYE, EYE, EYE].concat();
        let t3 = [0.0, 0.0, 0.0, 15.0, 0.0, 0.0, 30.0, 0.0, 0.0];
        assert_eq!(
            s.intersecting_pairs(&[0, 0, 0], &r3, &t3, None).unwrap(),
            vec![(0, 1), (1, 2)]
        );
        assert_eq!(
            s.intersecting_pairs(&[0, 0, 0], &r3, &t3, Some(2)).unwrap(),
            vec![(1, 2)]
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let s = set();
        assert!(s.intersecting_pairs(&[1], &EYE, &[0.0; 3], None).is_err());
        assert!(s
            .intersecting_pairs(&[0], &[2.0; 9], &[0.0; 3], None)
            .is_err());
        assert!(s
            .intersecting_pairs(&[0], &EYE, &[f64::NAN; 3], None)
            .is_err());
        assert!(s
            .intersecting_pairs(&[0], &EYE, &[0.0; 3], Some(1))
            .is_err());
        assert!(HullSet::new(&[&[0.0; 9]], &["flat".into()]).is_err());
        let plane = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0];
        assert!(HullSet::new(&[&plane], &["plane".into()]).is_err());
    }
}
