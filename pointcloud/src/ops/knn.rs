//! Nearest-neighbour queries over a cloud's positions, on kiddo's immutable k-d tree.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

use crate::error::{Error, Result};

/// A k-d tree over 3-D points; items are indices into the slice it was built from.
pub struct KnnIndex {
    tree: ImmutableKdTree<f32, 3>,
    len: usize,
}

/// One neighbour: its index and squared distance (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// Index into the indexed points.
    pub index: u32,
    /// Squared Euclidean distance to the query.
    pub dist2: f32,
}

impl KnnIndex {
    /// Builds the index; points must be finite.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] for non-finite points or more than `u32::MAX` of them.
    pub fn new(points: &[Point3<f32>]) -> Result<Self> {
        if points.len() > u32::MAX as usize {
            return Err(Error::inconsistent("cloud", "more than 2^32 points"));
        }
        if let Some(i) = points.iter().position(|p| p.coords.iter().any(|c| !c.is_finite())) {
            return Err(Error::inconsistent(
                "cloud",
                format!("point {i} is not finite; drop NaN points first"),
            ));
        }
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = if coords.is_empty() {
            ImmutableKdTree::new_from_slice(&[[0.0; 3]])
        } else {
            ImmutableKdTree::new_from_slice(&coords)
        }
        .map_err(|e| Error::inconsistent("cloud", format!("k-d tree construction: {e:?}")))?;
        Ok(Self { tree, len: points.len() })
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the index is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `k` nearest points to `q`, nearest first (the point itself included when it is indexed).
    pub fn nearest(&self, q: &Point3<f32>, k: usize) -> Vec<Neighbour> {
        let Some(k) = NonZeroUsize::new(k.min(self.len)) else { return Vec::new() };
        self.tree
            .query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| Neighbour { index: r.item, dist2: r.distance })
            .collect()
    }

    /// Every point within `radius` (m) of `q`, in no particular order.
    pub fn within(&self, q: &Point3<f32>, radius: f32) -> Vec<Neighbour> {
        if self.len == 0 {
            return Vec::new();
        }
        self.tree
            .query(&[q.x, q.y, q.z])
            .within::<SquaredEuclidean<f32>>(radius * radius)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| Neighbour { index: r.item, dist2: r.distance })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<Point3<f32>> {
        (0..1000).map(|i| Point3::new((i % 10) as f32, (i / 10 % 10) as f32, (i / 100) as f32)).collect()
    }

    #[test]
    fn knn_and_radius_agree_with_brute_force() -> Result<()> {
        let pts = grid();
        let idx = KnnIndex::new(&pts)?;
        let q = Point3::new(4.2, 5.1, 3.3);
        let got = idx.nearest(&q, 7);
        let mut brute: Vec<(f32, u32)> =
            pts.iter().enumerate().map(|(i, p)| ((p - q).norm_squared(), i as u32)).collect();
        brute.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(got.len(), 7);
        for (g, b) in got.iter().zip(&brute) {
            assert!((g.dist2 - b.0).abs() < 1e-5);
        }
        let mut within: Vec<u32> = idx.within(&q, 1.5).iter().map(|n| n.index).collect();
        within.sort_unstable();
        let mut expect: Vec<u32> = brute.iter().filter(|b| b.0 <= 2.25).map(|b| b.1).collect();
        expect.sort_unstable();
        assert_eq!(within, expect);
        assert!(KnnIndex::new(&[Point3::new(f32::NAN, 0.0, 0.0)]).is_err());
        let empty = KnnIndex::new(&[])?;
        assert!(empty.nearest(&q, 3).is_empty() && empty.within(&q, 1.0).is_empty());
        Ok(())
    }
}
