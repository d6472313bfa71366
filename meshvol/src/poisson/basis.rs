//! The finite-element basis: trilinear "hat" B-splines (degree 1) centred on the lattice vertices of each depth.
//!
//! The hat of vertex `v` at depth `d` is `B(x) = Π_a max(0, 1 - |x_a 2^d - v_a|)`; the hats of one depth span the
//! piecewise-trilinear functions on its lattice, and the hats of depth `d` are exact combinations of those of
//! depth `d + 1`, so a coarse solution is represented exactly on a finer lattice by its values at the vertices.

/// Local corner `l` of a cell (bits x = 1, y = 2, z = 4) as a lattice offset.
pub(crate) fn corner_offset(l: usize) -> [u32; 3] {
    [(l & 1) as u32, ((l >> 1) & 1) as u32, ((l >> 2) & 1) as u32]
}

/// The slot of a neighbour offset in {-1, 0, 1}³ within a 27-point stencil (centre = 13).
pub(crate) const fn stencil_slot(offset: [i32; 3]) -> usize {
    ((offset[0] + 1) + 3 * (offset[1] + 1) + 9 * (offset[2] + 1)) as usize
}

/// The neighbour offset of stencil slot `s`.
pub(crate) fn slot_offset(s: usize) -> [i32; 3] {
    let s = s as i32;
    [s % 3 - 1, (s / 3) % 3 - 1, s / 9 - 1]
}

/// Values of the 8 corner hats at local position `t` in a cell.
pub(crate) fn cell_hats(t: &[f64; 3]) -> [f64; 8] {
    std::array::from_fn(|l| {
        let o = corner_offset(l);
        (0..3).map(|a| if o[a] == 1 { t[a] } else { 1.0 - t[a] }).product()
    })
}

/// `∫ B_v B_{v+o}` along one axis, in cell units, for lattice vertex `v` of `0..=n` and offset `o` in {-1, 0, 1}:
/// the 1-D hat mass matrix, restricted to `[0, n]` (a face vertex has half a hat inside).
pub(crate) fn mass_1d(v: u32, o: i32, n: u32) -> f64 {
    let (left, right) = (v > 0, v < n);
    match o {
        0 => (f64::from(u8::from(left)) + f64::from(u8::from(right))) / 3.0,
        -1 if left => 1.0 / 6.0,
        1 if right => 1.0 / 6.0,
        _ => 0.0,
    }
}

/// `∫ B_{v+o} B_v'` along one axis (derivative per cell), restricted to `[0, n]`: `+½` from the cell left of `v`,
/// `-½` from the cell right of it, for the neighbours that share that cell.
pub(crate) fn cross_1d(v: u32, o: i32, n: u32) -> f64 {
    let (left, right) = (v > 0, v < n);
    let from_left = if left && o <= 0 { 0.5 } else { 0.0 };
    let from_right = if right && o >= 0 { -0.5 } else { 0.0 };
    from_left + from_right
}

/// `∫ B_v' B_{v+o}'` along one axis (derivatives per cell), restricted to `[0, n]`: the 1-D hat stiffness.
pub(crate) fn stiff_1d(v: u32, o: i32, n: u32) -> f64 {
    let (left, right) = (v > 0, v < n);
    match o {
        0 => f64::from(u8::from(left)) + f64::from(u8::from(right)),
        -1 if left => -1.0,
        1 if right => -1.0,
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hats_are_a_partition_of_unity() {
        let v = cell_hats(&[0.2, 0.7, 0.45]);
        assert!((v.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // Corner 0 at t: (0.8)(0.3)(0.55).
        assert!((v[0] - 0.8 * 0.3 * 0.55).abs() < 1e-15);
    }

    #[test]
    fn one_dimensional_integrals_match_quadrature() {
        // Hats on [0, 3] by the midpoint rule on a fine grid, against the closed forms, also at the faces.
        let n = 3u32;
        let hat = |v: u32, x: f64| (1.0 - (x - f64::from(v)).abs()).max(0.0);
        let slope = |v: u32, x: f64| {
            let d = x - f64::from(v);
            if d.abs() >= 1.0 {
                0.0
            } else if d < 0.0 {
                1.0
            } else {
                -1.0
            }
        };
        let steps = 30_000;
        for v in 0..=n {
            for o in -1i32..=1 {
                let w = v as i32 + o;
                if !(0..=n as i32).contains(&w) {
                    continue;
                }
                let (mut m, mut c, mut k) = (0.0, 0.0, 0.0);
                for s in 0..steps {
                    let x = (f64::from(s) + 0.5) / f64::from(steps) * f64::from(n);
                    let dx = f64::from(n) / f64::from(steps);
                    m += hat(v, x) * hat(w as u32, x) * dx;
                    c += hat(w as u32, x) * slope(v, x) * dx;
                    k += slope(w as u32, x) * slope(v, x) * dx;
                }
                assert!((m - mass_1d(v, o, n)).abs() < 1e-6, "mass {v} {o}: {m}");
                assert!((c - cross_1d(v, o, n)).abs() < 1e-6, "cross {v} {o}: {c}");
                assert!((k - stiff_1d(v, o, n)).abs() < 1e-6, "stiffness {v} {o}: {k}");
            }
            // Constants are in the stiffness's kernel.
            assert_eq!((-1..=1).map(|o| stiff_1d(v, o, n)).sum::<f64>(), 0.0);
        }
    }

    #[test]
    fn slots_round_trip() {
        for s in 0..27 {
            assert_eq!(stencil_slot(slot_offset(s)), s);
        }
        assert_eq!(stencil_slot([0, 0, 0]), 13);
    }
}
