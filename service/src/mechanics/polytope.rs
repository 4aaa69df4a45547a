//! A convex polytope grown point by point (an incremental 3-D convex hull), for the
//! certified search of [`super::manifold`]: its points lie in the set of resisted pulls,
//! so its nearest face bounds the least effort from below.
//!
//! Faces are triangles wound counter-clockwise seen from outside; each keeps its outward
//! unit normal `n` and its plane's offset `h = n·a` (the plane's distance from the origin
//! when the origin is inside). A point beyond some faces replaces them by a fan from the
//! point to their horizon. A handful of solves bring tens of points: the search is linear in
//! the faces and costs microseconds next to a solve.

use nalgebra::Vector3;

/// One face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    /// Its corners, indices into [`Polytope::points`], counter-clockwise from outside.
    pub corners: [usize; 3],
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// `normal · corner`: the plane's distance from the origin (positive when the origin is
    /// inside).
    pub offset: f64,
}

/// A convex polytope whose interior holds the origin.
#[derive(Debug, Clone, PartialEq)]
pub struct Polytope {
    points: Vec<Vector3<f64>>,
    faces: Vec<Face>,
    /// Distances below this (relative to the largest point) count as on a plane.
    eps: f64,
}

/// Relative distance from a plane below which a point counts as on it.
const ON_PLANE: f64 = 1e-9;

impl Polytope {
    /// The hull of `points`, if it holds the origin strictly inside (every face's plane a
    /// positive distance from it); `None` when the points are flat, too few, or leave the
    /// origin outside or on the boundary.
    pub fn around_origin(points: &[Vector3<f64>]) -> Option<Self> {
        let scale = points.iter().map(|p| p.norm()).fold(0.0, f64::max);
        if points.len() < 4 || !(scale.is_finite() && scale > 0.0) {
            return None;
        }
        let eps = ON_PLANE * scale;
        // A first tetrahedron of far-apart points: the farthest from the first, then from
        // their line, then from their plane.
        let farthest = |key: &dyn Fn(&Vector3<f64>) -> f64| {
            (0..points.len())
                .map(|i| (i, key(&points[i])))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .expect("at least four points")
        };
        let p0 = points[0];
        let (i1, d1) = farthest(&|p| (p - p0).norm());
        if d1 <= eps {
            return None;
        }
        let axis = (points[i1] - p0) / d1;
        let (i2, d2) = farthest(&|p| (p - p0).cross(&axis).norm());
        if d2 <= eps {
            return None;
        }
        let up = (points[i1] - p0).cross(&(points[i2] - p0)).normalize();
        let (i3, _) = farthest(&|p| (p - p0).dot(&up).abs());
        if (points[i3] - p0).dot(&up).abs() <= eps {
            return None;
        }
        let mut hull = Self {
            points: points.to_vec(),
            faces: Vec::new(),
            eps,
        };
        let (a, b, c, d) = if (points[i3] - p0).dot(&up) > 0.0 {
            // d lies on the side `up` points to: the face a b c faces away from it.
            (0, i2, i1, i3)
        } else {
            (0, i1, i2, i3)
        };
        for corners in [[a, b, c], [a, d, b], [b, d, c], [c, d, a]] {
            hull.faces.push(hull.face(corners)?);
        }
        for i in 0..points.len() {
            if ![0, i1, i2, i3].contains(&i) {
                hull.grow(i);
            }
        }
        hull.faces
            .iter()
            .all(|f| f.offset > hull.eps)
            .then_some(hull)
    }

    /// The face of `corners` with its normal, `None` when they are (nearly) collinear.
    fn face(&self, corners: [usize; 3]) -> Option<Face> {
        let [a, b, c] = corners.map(|i| self.points[i]);
        let n = (b - a).cross(&(c - a));
        let area2 = n.norm();
        // (NaN, from points not finite, is no face either.)
        if area2.is_nan() || area2 <= self.eps * self.eps {
            return None;
        }
        let normal = n / area2;
        Some(Face {
            corners,
            normal,
            offset: normal.dot(&a),
        })
    }

    /// Adds point `p`. Returns whether it lay beyond a face (the polytope grew); a point
    /// inside or on the boundary changes nothing.
    pub fn add(&mut self, p: Vector3<f64>) -> bool {
        if !p.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.points.push(p);
        let grew = self.grow(self.points.len() - 1);
        if !grew {
            self.points.pop();
        }
        grew
    }

    /// Takes point `i` (already in `points`) into the hull.
    fn grow(&mut self, i: usize) -> bool {
        let p = self.points[i];
        let visible: Vec<bool> = self
            .faces
            .iter()
            .map(|f| f.normal.dot(&p) - f.offset > self.eps)
            .collect();
        if !visible.contains(&true) {
            return false;
        }
        // The horizon: edges of visible faces whose other face is not visible (that face
        // holds the edge the other way round).
        let edges: Vec<(usize, usize)> = self
            .faces
            .iter()
            .zip(&visible)
            .filter(|(_, v)| **v)
            .flat_map(|(f, _)| {
                let [a, b, c] = f.corners;
                [(a, b), (b, c), (c, a)]
            })
            .collect();
        let horizon: Vec<(usize, usize)> = edges
            .iter()
            .copied()
            .filter(|&(a, b)| !edges.contains(&(b, a)))
            .collect();
        let mut kept: Vec<Face> = self
            .faces
            .iter()
            .zip(&visible)
            .filter(|(_, v)| !**v)
            .map(|(f, _)| *f)
            .collect();
        for (a, b) in horizon {
            // A sliver face (the point on the line of a horizon edge) has no normal of its
            // own; its neighbours cover it within the tolerance.
            if let Some(f) = self.face([a, b, i]) {
                kept.push(f);
            }
        }
        self.faces = kept;
        true
    }

    /// The face nearest the origin: its plane's distance is the least distance from the
    /// origin to the boundary.
    pub fn nearest(&self) -> Face {
        *self
            .faces
            .iter()
            .min_by(|a, b| a.offset.total_cmp(&b.offset))
            .expect("a polytope has faces")
    }

    /// Its faces.
    pub fn faces(&self) -> &[Face] {
        &self.faces
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fib(n: usize, r: impl Fn(Vector3<f64>) -> f64) -> Vec<Vector3<f64>> {
        super::super::manifold::fibonacci(n)
            .into_iter()
            .map(|d| {
                let d = Vector3::from(d);
                d * r(d)
            })
            .collect()
    }

    /// Every point is inside or on every face's plane.
    fn holds_all(h: &Polytope, pts: &[Vector3<f64>]) {
        for f in h.faces() {
            for p in pts {
                assert!(
                    f.normal.dot(p) - f.offset <= 1e-9,
                    "{p:?} beyond a face by {}",
                    f.normal.dot(p) - f.offset
                );
            }
        }
    }

    #[test]
    fn the_hull_of_points_on_a_sphere_holds_them_all_and_is_closed() {
        let pts = fib(40, |_| 2.0);
        let h = Polytope::around_origin(&pts).expect("encloses the origin");
        holds_all(&h, &pts);
        // Every point of a sphere is a vertex; a closed triangulated hull of V vertices has
        // 2V − 4 faces (Euler).
        assert_eq!(h.faces().len(), 2 * pts.len() - 4);
        // Each edge is in exactly two faces, once each way.
        let mut edges: Vec<(usize, usize)> = h
            .faces()
            .iter()
            .flat_map(|f| {
                let [a, b, c] = f.corners;
                [(a, b), (b, c), (c, a)]
            })
            .collect();
        edges.sort();
        for &(a, b) in &edges {
            assert!(edges.binary_search(&(b, a)).is_ok(), "edge {a}-{b} is open");
        }
        // Inscribed in the sphere: the nearest face is inside it, not far.
        let near = h.nearest().offset;
        assert!(near < 2.0 && near > 1.6, "{near}");
    }

    #[test]
    fn a_point_beyond_grows_it_and_one_inside_changes_nothing() {
        let pts = fib(16, |_| 1.0);
        let mut h = Polytope::around_origin(&pts).unwrap();
        let faces = h.faces().to_vec();
        assert!(!h.add(Vector3::new(0.1, 0.2, 0.1)), "inside");
        assert_eq!(h.faces(), &faces[..]);
        let before = h.nearest();
        // Beyond the nearest face, along its normal.
        let out = before.normal * 3.0;
        assert!(h.add(out));
        let mut all = pts.clone();
        all.push(out);
        holds_all(&h, &all);
        assert!(h.faces().iter().all(|f| f.offset > 0.0));
        assert!(
            h.nearest().offset >= before.offset - 1e-12,
            "it never shrinks"
        );
    }

    #[test]
    fn points_that_leave_the_origin_outside_or_are_flat_have_no_hull() {
        // A half sphere of directions, shifted: the origin is outside.
        let pts: Vec<_> = fib(20, |_| 1.0)
            .into_iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 1.5))
            .collect();
        assert!(Polytope::around_origin(&pts).is_none());
        // On the boundary: one point at the origin, the rest around it on one side.
        let mut half: Vec<_> = fib(20, |_| 1.0).into_iter().filter(|p| p.z > 0.0).collect();
        half.push(Vector3::zeros());
        assert!(Polytope::around_origin(&half).is_none());
        // Flat.
        let flat: Vec<_> = (0..8)
            .map(|i| {
                let a = i as f64;
                Vector3::new(a.cos(), a.sin(), 0.0)
            })
            .collect();
        assert!(Polytope::around_origin(&flat).is_none());
        assert!(Polytope::around_origin(&flat[..3]).is_none());
    }

    #[test]
    fn the_nearest_face_of_a_box_is_its_closest_side() {
        // The corners of a box 2 × 4 × 6 around the origin: the nearest faces are x = ±1.
        let mut pts = Vec::new();
        for x in [-1.0, 1.0] {
            for y in [-2.0, 2.0] {
                for z in [-3.0, 3.0] {
                    pts.push(Vector3::new(x, y, z));
                }
            }
        }
        let h = Polytope::around_origin(&pts).unwrap();
        holds_all(&h, &pts);
        let f = h.nearest();
        assert!((f.offset - 1.0).abs() < 1e-12, "{f:?}");
        assert!((f.normal.x.abs() - 1.0).abs() < 1e-12, "{f:?}");
        // 6 sides of 2 triangles each.
        assert_eq!(h.faces().len(), 12);
    }
}
