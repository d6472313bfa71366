//! File helpers shared by every reader and writer: atomic writes, whole-file reads, greyscale PNG.

mod atomic;
pub mod png;

pub use atomic::{read_bytes, temp_beside, write_atomic};
pub mod path_json;
pub mod pcd;
pub mod ply;

/// Positions of the first item that appears twice in `items` (its first and second appearance): readers use it
/// to refuse a duplicated id or name with both places named, rather than let the last one win.
pub fn first_duplicate<T: Ord>(items: &[T]) -> Option<(usize, usize)> {
    let mut seen = std::collections::BTreeMap::new();
    items.iter().enumerate().find_map(|(k, item)| seen.insert(item, k).map(|first| (first, k)))
}

#[cfg(test)]
mod tests {
    use super::first_duplicate;

    #[test]
    fn first_duplicate_names_both_places() {
        assert_eq!(first_duplicate(&[3, 1, 4, 1, 5, 4]), Some((1, 3)));
        assert_eq!(first_duplicate(&["a", "b"]), None);
        assert_eq!(first_duplicate::<u8>(&[]), None);
    }
}
