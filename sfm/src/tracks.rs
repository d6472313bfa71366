//! Tracks: keypoints linked by verified matches across images (union-find), the units that incremental
//! mapping triangulates.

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

/// Joins the verified matches of image pairs into tracks of at least two images. A track that holds two
/// keypoints of the same image is ambiguous there: that image's observations are dropped from it.
pub fn build_tracks(
    keypoint_counts: &[usize],
    pairs: &[((usize, usize), Vec<Match>)],
) -> Vec<Vec<Observation>> {
    let mut offset = Vec::with_capacity(keypoint_counts.len() + 1);
    offset.push(0usize);
    for &n in keypoint_counts {
        offset.push(offset[offset.len() - 1] + n);
    }
    let mut parent: Vec<usize> = (0..offset[keypoint_counts.len()]).collect();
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
    for image in 0..keypoint_counts.len() {
        for k in 0..keypoint_counts[image] {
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
            for (k, o) in t.iter().enumerate() {
                let dup =
                    (k > 0 && t[k - 1].image == o.image) || (k + 1 < t.len() && t[k + 1].image == o.image);
                if !dup {
                    keep.push(*o);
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
    fn chains_join_and_conflicts_drop_the_ambiguous_image() {
        let m = |a, b| Match { a, b };
        let pairs = vec![
            ((0, 1), vec![m(0, 5), m(1, 6)]),
            ((1, 2), vec![m(5, 2), m(6, 3)]),
            // Keypoint 1 of image 0 also reaches keypoint 2 of image 2, which already joins keypoint 0 of image 0.
            ((0, 2), vec![m(1, 2)]),
        ];
        let tracks = build_tracks(&[4, 8, 4], &pairs);
        let o = |image, keypoint| Observation { image, keypoint };
        // Track {0:0, 1:5, 2:2, 0:1, 1:6, 2:3} holds two keypoints of each image: nothing unambiguous is left.
        assert!(tracks.is_empty(), "{tracks:?}");
        let tracks = build_tracks(&[4, 8, 4], &pairs[..2]);
        assert_eq!(tracks, vec![vec![o(0, 0), o(1, 5), o(2, 2)], vec![o(0, 1), o(1, 6), o(2, 3)]]);
    }
}
