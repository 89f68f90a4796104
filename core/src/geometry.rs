//! Planar geometry: `ConvexPolygon` (counter-clockwise, with its outward unit face normals),
//! inflation by the robot radius, point and segment tests, distance, and the axis-aligned `Rect` used
//! for the world and the goal region.
//!
//! Naming: a polygon holds `a_j · p ≤ b_j` for every face j on its inside (paper eq.
//! obs_linear_inequalities), so a point is outside exactly when some face has `a_j · p > b_j`.

use crate::math;
use serde::Serialize;

pub type Point = [f64; 2];

#[inline]
fn dot(a: Point, b: Point) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

#[inline]
fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
fn cross(a: Point, b: Point) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Why a vertex list is not a usable convex polygon.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PolygonError {
    #[error("a polygon needs at least 3 vertices, got {0}")]
    TooFewVertices(usize),
    #[error("the vertices are not convex (or repeat / are collinear) at vertex {0}")]
    NotConvex(usize),
    #[error("vertex {0} is not finite")]
    NonFinite(usize),
}

/// A convex polygon with vertices in counter-clockwise order and one half-plane per edge.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConvexPolygon {
    vertices: Vec<Point>,
    /// Outward unit normal of edge `j` (from vertex j to j+1).
    #[serde(skip)]
    normals: Vec<Point>,
    /// Offsets: `a_j · p ≤ b_j` inside.
    #[serde(skip)]
    offsets: Vec<f64>,
}

impl ConvexPolygon {
    /// Accepts either orientation; rejects non-convex, degenerate or repeated vertices.
    pub fn new(mut vertices: Vec<Point>) -> Result<Self, PolygonError> {
        let n = vertices.len();
        if n < 3 {
            return Err(PolygonError::TooFewVertices(n));
        }
        if let Some(i) = vertices
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(PolygonError::NonFinite(i));
        }
        let area2: f64 = (0..n)
            .map(|i| cross(vertices[i], vertices[(i + 1) % n]))
            .sum();
        if area2 < 0.0 {
            vertices.reverse();
        }
        let scale = vertices
            .iter()
            .fold(1.0_f64, |m, p| m.max(p[0].abs()).max(p[1].abs()));
        for i in 0..n {
            let a = vertices[i];
            let b = vertices[(i + 1) % n];
            let c = vertices[(i + 2) % n];
            // Strictly left turns only: a straight or reflex corner is not a proper convex vertex.
            if cross(sub(b, a), sub(c, b)) <= 1e-12 * scale * scale {
                return Err(PolygonError::NotConvex((i + 1) % n));
            }
        }
        if !area2.is_finite() {
            return Err(PolygonError::NonFinite(0));
        }
        let mut normals = Vec::with_capacity(n);
        let mut offsets = Vec::with_capacity(n);
        for i in 0..n {
            let e = sub(vertices[(i + 1) % n], vertices[i]);
            let len = dot(e, e).sqrt();
            let a = [e[1] / len, -e[0] / len];
            normals.push(a);
            offsets.push(dot(a, vertices[i]));
        }
        // Winding-number convexity: the turns above can all be left while the boundary winds twice.
        let total_turn: f64 = (0..n)
            .map(|i| {
                let a = normals[i];
                let b = normals[(i + 1) % n];
                math::atan2(cross(a, b), dot(a, b))
            })
            .sum();
        if (total_turn - 2.0 * std::f64::consts::PI).abs() > 1e-6 {
            return Err(PolygonError::NotConvex(0));
        }
        Ok(Self {
            vertices,
            normals,
            offsets,
        })
    }

    /// `[x_min, y_min, width, height]`, the authors' obstacle format. Width and height must be > 0.
    pub fn rect(x_min: f64, y_min: f64, width: f64, height: f64) -> Result<Self, PolygonError> {
        Self::new(vec![
            [x_min, y_min],
            [x_min + width, y_min],
            [x_min + width, y_min + height],
            [x_min, y_min + height],
        ])
    }

    pub fn vertices(&self) -> &[Point] {
        &self.vertices
    }

    pub fn normals(&self) -> &[Point] {
        &self.normals
    }

    pub fn offsets(&self) -> &[f64] {
        &self.offsets
    }

    pub fn face_count(&self) -> usize {
        self.vertices.len()
    }

    /// Vertex average: the reference point whose position a tracked obstacle's state holds.
    pub fn centroid(&self) -> Point {
        let n = self.vertices.len() as f64;
        let s = self
            .vertices
            .iter()
            .fold([0.0, 0.0], |acc, p| [acc[0] + p[0], acc[1] + p[1]]);
        [s[0] / n, s[1] / n]
    }

    /// The polygon moved by `d`.
    pub fn translated(&self, d: Point) -> Self {
        Self {
            vertices: self
                .vertices
                .iter()
                .map(|p| [p[0] + d[0], p[1] + d[1]])
                .collect(),
            normals: self.normals.clone(),
            offsets: self
                .normals
                .iter()
                .zip(&self.offsets)
                .map(|(a, b)| b + dot(*a, d))
                .collect(),
        }
    }

    /// Every face pushed out by `radius`. This contains the Minkowski sum with the disk of that
    /// radius (its corners are sharp where the exact sum is rounded), so a robot centre outside the
    /// inflated polygon is at least `radius` from the obstacle: inflation errs on the safe side.
    pub fn inflated(&self, radius: f64) -> Self {
        let n = self.vertices.len();
        let offsets: Vec<f64> = self.offsets.iter().map(|b| b + radius).collect();
        let vertices = (0..n)
            .map(|i| {
                // Vertex i joins edge i-1 and edge i: intersect their offset lines.
                let j = (i + n - 1) % n;
                let (a1, b1) = (self.normals[j], offsets[j]);
                let (a2, b2) = (self.normals[i], offsets[i]);
                let det = cross(a1, a2);
                [
                    (b1 * a2[1] - b2 * a1[1]) / det,
                    (a1[0] * b2 - a2[0] * b1) / det,
                ]
            })
            .collect();
        Self {
            vertices,
            normals: self.normals.clone(),
            offsets,
        }
    }

    /// Closed containment: points on the boundary count as inside.
    pub fn contains(&self, p: Point) -> bool {
        self.normals
            .iter()
            .zip(&self.offsets)
            .all(|(a, b)| dot(*a, p) <= *b)
    }

    /// Signed distance of `p` to the boundary of the face set, `max_j (a_j·p − b_j)`: positive outside.
    /// (Outside, it is a lower bound on the Euclidean distance; exact near faces.)
    pub fn face_margin(&self, p: Point) -> f64 {
        self.normals
            .iter()
            .zip(&self.offsets)
            .map(|(a, b)| dot(*a, p) - b)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Euclidean distance from `p` to the polygon (0 inside).
    pub fn distance(&self, p: Point) -> f64 {
        if self.contains(p) {
            return 0.0;
        }
        let n = self.vertices.len();
        (0..n)
            .map(|i| segment_point_distance(self.vertices[i], self.vertices[(i + 1) % n], p))
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether the closed segment `p → q` touches the closed polygon (separating-axis test over the
    /// face normals and the segment normal; touching counts as intersecting).
    pub fn intersects_segment(&self, p: Point, q: Point) -> bool {
        for (a, b) in self.normals.iter().zip(&self.offsets) {
            if dot(*a, p) > *b && dot(*a, q) > *b {
                return false;
            }
        }
        let d = sub(q, p);
        let nrm = [-d[1], d[0]];
        if nrm == [0.0, 0.0] {
            return self.contains(p);
        }
        let c = dot(nrm, p);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in &self.vertices {
            let s = dot(nrm, *v) - c;
            lo = lo.min(s);
            hi = hi.max(s);
        }
        lo <= 0.0 && hi >= 0.0
    }
}

fn segment_point_distance(a: Point, b: Point, p: Point) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c = [a[0] + t * ab[0], a[1] + t * ab[1]];
    let d = sub(p, c);
    dot(d, d).sqrt()
}

/// An axis-aligned rectangle `[x_min, x_max] × [y_min, y_max]`: the world and the goal region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rect {
    pub x: [f64; 2],
    pub y: [f64; 2],
}

impl Rect {
    pub fn contains(&self, p: Point) -> bool {
        p[0] >= self.x[0] && p[0] <= self.x[1] && p[1] >= self.y[0] && p[1] <= self.y[1]
    }

    /// Shrunk by `margin` on every side: where a disk of that radius fits inside.
    pub fn shrunk(&self, margin: f64) -> Rect {
        Rect {
            x: [self.x[0] + margin, self.x[1] - margin],
            y: [self.y[0] + margin, self.y[1] - margin],
        }
    }

    pub fn center(&self) -> Point {
        [0.5 * (self.x[0] + self.x[1]), 0.5 * (self.y[0] + self.y[1])]
    }

    /// The four half-planes `a·p ≤ b` of the inside (order: x_max, y_max, x_min, y_min faces).
    pub fn half_planes(&self) -> [(Point, f64); 4] {
        [
            ([1.0, 0.0], self.x[1]),
            ([0.0, 1.0], self.y[1]),
            ([-1.0, 0.0], -self.x[0]),
            ([0.0, -1.0], -self.y[0]),
        ]
    }

    /// Distance from an inside point to the nearest side (negative outside).
    pub fn inner_margin(&self, p: Point) -> f64 {
        (p[0] - self.x[0])
            .min(self.x[1] - p[0])
            .min(p[1] - self.y[0])
            .min(self.y[1] - p[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rect_faces_and_inflation() {
        let r = ConvexPolygon::rect(1.5, 1.0, 0.5, 3.2).unwrap();
        assert_eq!(r.face_count(), 4);
        let inf = r.inflated(0.255);
        let v = inf.vertices();
        assert!((v[0][0] - 1.245).abs() < 1e-12 && (v[0][1] - 0.745).abs() < 1e-12);
        assert!((v[2][0] - 2.255).abs() < 1e-12 && (v[2][1] - 4.455).abs() < 1e-12);
        assert!(inf.contains([1.25, 0.75]));
        assert!(!inf.contains([1.24, 0.75]));
    }

    #[test]
    fn clockwise_input_is_reoriented_and_non_convex_rejected() {
        let cw = ConvexPolygon::new(vec![[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]).unwrap();
        assert!(cw.contains([0.5, 0.5]));
        assert!(!cw.contains([1.5, 0.5]));
        let dart = vec![[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [1.0, 2.0]];
        assert!(matches!(
            ConvexPolygon::new(dart),
            Err(PolygonError::NotConvex(_))
        ));
        assert!(matches!(
            ConvexPolygon::new(vec![[0.0, 0.0], [1.0, 0.0]]),
            Err(PolygonError::TooFewVertices(2))
        ));
    }

    #[test]
    fn segments() {
        let r = ConvexPolygon::rect(0.0, 0.0, 1.0, 1.0).unwrap();
        assert!(r.intersects_segment([-1.0, 0.5], [2.0, 0.5]));
        assert!(!r.intersects_segment([-1.0, 1.5], [2.0, 1.5]));
        // Passes the corner diagonally without touching.
        assert!(!r.intersects_segment([-0.5, 1.0], [0.0, 1.6]));
        assert!(r.intersects_segment([0.5, 0.5], [0.5, 0.5]));
        assert!(r.intersects_segment([-0.5, 1.3], [1.3, -0.5]));
    }

    proptest! {
        /// A point inside the inflated polygon is within `radius` of the obstacle or inside it,
        /// and every point within `radius` of the obstacle is inside the inflated polygon.
        #[test]
        fn inflation_contains_the_minkowski_sum(
            x in -3.0f64..3.0, y in -3.0f64..3.0, radius in 0.01f64..1.0,
        ) {
            let poly = ConvexPolygon::new(vec![[0.0, 0.0], [2.0, -0.5], [2.5, 1.0], [0.5, 1.5]]).unwrap();
            let inf = poly.inflated(radius);
            if poly.distance([x, y]) <= radius {
                prop_assert!(inf.contains([x, y]));
            }
            if !inf.contains([x, y]) {
                prop_assert!(poly.distance([x, y]) > radius - 1e-12);
            }
        }

        #[test]
        fn segment_test_agrees_with_dense_sampling(
            px in -2.0f64..3.0, py in -2.0f64..3.0, qx in -2.0f64..3.0, qy in -2.0f64..3.0,
        ) {
            let poly = ConvexPolygon::rect(0.0, 0.0, 1.0, 1.0).unwrap();
            let hit = poly.intersects_segment([px, py], [qx, qy]);
            let sampled = (0..=2000).any(|k| {
                let t = k as f64 / 2000.0;
                poly.contains([px + t * (qx - px), py + t * (qy - py)])
            });
            // Sampling can miss a grazing hit, never invent one.
            if sampled { prop_assert!(hit); }
            if hit && !sampled {
                // A real but grazing intersection: the segment passes within a sample spacing.
                let len = ((qx - px).powi(2) + (qy - py).powi(2)).sqrt();
                let close = (0..=2000).map(|k| {
                    let t = k as f64 / 2000.0;
                    poly.distance([px + t * (qx - px), py + t * (qy - py)])
                }).fold(f64::INFINITY, f64::min);
                prop_assert!(close <= len / 2000.0 + 1e-12);
            }
        }
    }
}
