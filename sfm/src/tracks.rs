//! Tracks: keypoints linked by verified matches across images (union-find), the units that incremental
//! mapping triangulates.

use nalgebra::Point2;
use rustc_hash::FxHashMap;

use crate::matching::Match;
use crate::reconstruction::Observation;

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// Keypoints of one image closer than this (px) in one track are one point found twice (affine simulation
/// finds the same corner in several simulated views).
pub const DUPLICATE_PX: f64 = 1.5;

/// Joins the verified matches of image pairs into tracks of at least two images. A track that holds several
/// keypoints of one image keeps the first when they all lie within [`DUPLICATE_PX`] of it (the same point
/// detected twice); otherwise the track is ambiguous there and that image's observations are dropped.
pub fn build_tracks(
    keypoints: &[Vec<Point2<f64>>],
    pairs: &[((usize, usize), Vec<Match>)],
) -> Vec<Vec<Observation>> {
    let mut offset = Vec::with_capacity(keypoints.len() + 1);
    offset.push(0usize);
    for k in keypoints {
        offset.push(offset[offset.len() - 1] + k.len());
    }
    let mut parent: Vec<usize> = (0..offset[keypoints.len()]).collect();
    let mut linked = vec![false; parent.len()];
    for ((i, j), matches) in pairs {
        for m in matches {
            let (a, b) = (offset[*i] + m.a as usize, offset[*j] + m.b as usize);
            linked[a] = true;
            linked[b] = true;
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut groups: FxHashMap<usize, Vec<Observation>> = FxHashMap::default();
    for (image, kps) in keypoints.iter().enumerate() {
        for k in 0..kps.len() {
            let node = offset[image] + k;
            if linked[node] {
                let root = find(&mut parent, node);
                groups.entry(root).or_default().push(Observation { image, keypoint: k });
            }
        }
    }
    let mut tracks: Vec<Vec<Observation>> = groups
        .into_values()
        .filter_map(|mut t| {
            t.sort_unstable();
            let mut keep = Vec::with_capacity(t.len());
            for same in t.chunk_by(|a, b| a.image == b.image) {
                let first = keypoints[same[0].image][same[0].keypoint];
                let one_point =
                    same.iter().all(|o| (keypoints[o.image][o.keypoint] - first).norm() <= DUPLICATE_PX);
                if one_point {
                    keep.push(same[0]);
                }
            }
            (keep.len() >= 2).then_some(keep)
        })
        .collect();
    tracks.sort_unstable();
    tracks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_join_duplicates_merge_and_conflicts_drop_the_ambiguous_image() {
        let m = |a, b| Match { a, b };
        let grid = |n: usize| (0..n).map(|k| Point2::new(10.0 * k as f64, 0.0)).collect::<Vec<_>>();
        let mut keypoints = vec![grid(4), grid(8), grid(4)];
        let pairs = vec![
            ((0, 1), vec![m(0, 5), m(1, 6)]),
            ((1, 2), vec![m(5, 2), m(6, 3)]),
            // Keypoint 1 of image 0 also reaches keypoint 2 of image 2, which already joins keypoint 0 of image 0.
            ((0, 2), vec![m(1, 2)]),
        ];
        let o = |image, keypoint| Observation { image, keypoint };
        // Track {0:0, 0:1, 1:5, 1:6, 2:2, 2:3}: two distinct keypoints in every image, nothing unambiguous left.
        assert!(build_tracks(&keypoints, &pairs).is_empty());
        let tracks = build_tracks(&keypoints, &pairs[..2]);
        assert_eq!(tracks, vec![vec![o(0, 0), o(1, 5), o(2, 2)], vec![o(0, 1), o(1, 6), o(2, 3)]]);
        // The same corner found twice in each image (1 px apart) is one point: one track, first keypoints kept.
        for k in &mut keypoints {
            k[1] = k[0] + nalgebra::Vector2::new(1.0, 0.0);
        }
        keypoints[1][6] = keypoints[1][5] + nalgebra::Vector2::new(0.0, 1.0);
        keypoints[2][3] = keypoints[2][2] + nalgebra::Vector2::new(0.0, 1.0);
        assert_eq!(build_tracks(&keypoints, &pairs), vec![vec![o(0, 0), o(1, 5), o(2, 2)]]);
    }
}
