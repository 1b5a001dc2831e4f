//! 3x3 rotations and Euler angles in BVH's convention (the one
//! `core::bvh::fk` uses): a joint's rotation is the product of its rotation
//! channels' elementary rotations in the order the CHANNELS line lists them
//! (`Zrotation Xrotation Yrotation` is `Rz * Rx * Ry`), angles in degrees.

use crate::core::bvh::Joint;

/// Row-major 3x3 matrix, `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

pub(crate) const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The six orders of three distinct axes (0 = X, 1 = Y, 2 = Z), first
/// channel first.
pub const EULER_ORDERS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

pub(crate) fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c];
        }
    }
    out
}

pub(crate) fn transpose(a: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = a[c][r];
        }
    }
    out
}

pub(crate) fn mul_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// The elementary rotation about axis 0, 1 or 2 (X, Y, Z) by `radians`.
pub(crate) fn axis_rotation(axis: usize, radians: f64) -> Mat3 {
    let (s, c) = radians.sin_cos();
    let (b, d) = ((axis + 1) % 3, (axis + 2) % 3);
    let mut m = IDENTITY;
    m[b][b] = c;
    m[b][d] = -s;
    m[d][b] = s;
    m[d][d] = c;
    m
}

/// `R_axes[0](a0) * R_axes[1](a1) * R_axes[2](a2)`, angles in degrees.
pub fn rotation_from_euler(axes: [usize; 3], degrees: [f64; 3]) -> Mat3 {
    let mut m = IDENTITY;
    for (&axis, &d) in axes.iter().zip(&degrees) {
        m = mul(&m, &axis_rotation(axis, d.to_radians()));
    }
    m
}

/// The angles (degrees) that `rotation_from_euler(axes, ..)` turns back
/// into `m`, for `axes` a permutation of 0, 1, 2 and `m` a rotation. The
/// middle angle is in [-90, 90]; at gimbal lock (middle angle +-90) the last
/// angle is 0. Exact up to rounding: recomposing gives `m` to ~1e-15.
///
/// # Panics
/// When `axes` is not a permutation of 0, 1, 2.
pub fn euler_from_rotation(axes: [usize; 3], m: &Mat3) -> [f64; 3] {
    let [i, j, k] = axes;
    assert!(
        i < 3 && j < 3 && k < 3 && i != j && j != k && i != k,
        "{axes:?} is not an order of the three axes"
    );
    // +1 for the cyclic orders (XYZ, YZX, ZXY), -1 for the others.
    let sigma = if j == (i + 1) % 3 { 1.0 } else { -1.0 };
    let sin_b = (sigma * m[i][k]).clamp(-1.0, 1.0);
    let b = sin_b.asin();
    let cos_b = (m[i][i] * m[i][i] + m[i][j] * m[i][j]).sqrt();
    let (a, c) = if cos_b > 1e-12 {
        (
            (-sigma * m[j][k]).atan2(m[k][k]),
            (-sigma * m[i][j]).atan2(m[i][i]),
        )
    } else {
        // R = R_i(a) R_j(+-90): column j is R_i(a) e_j = cos a e_j + sigma sin a e_k.
        ((sigma * m[k][j]).atan2(m[j][j]), 0.0)
    };
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// A joint's local rotation in one frame's channel values: its rotation
/// channels composed in file order (identity without any).
pub fn joint_rotation(joint: &Joint, frame: &[f32]) -> Mat3 {
    let mut m = IDENTITY;
    for (i, ch) in joint.channels.iter().enumerate() {
        if ch.is_rotation() {
            let v = frame.get(joint.channel_start + i).copied().unwrap_or(0.0);
            m = mul(&m, &axis_rotation(ch.axis(), f64::from(v).to_radians()));
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    use super::EULER_ORDERS as ORDERS;

    fn max_diff(a: &Mat3, b: &Mat3) -> f64 {
        (0..9)
            .map(|i| (a[i / 3][i % 3] - b[i / 3][i % 3]).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn elementary_rotations_turn_the_next_axis_towards_the_one_after() {
        let q = std::f64::consts::FRAC_PI_2;
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(
            mul_vec(&axis_rotation(0, q), [0.0, 1.0, 0.0]),
            [0.0, 0.0, 1.0]
        ));
        assert!(close(
            mul_vec(&axis_rotation(1, q), [0.0, 0.0, 1.0]),
            [1.0, 0.0, 0.0]
        ));
        assert!(close(
            mul_vec(&axis_rotation(2, q), [1.0, 0.0, 0.0]),
            [0.0, 1.0, 0.0]
        ));
    }

    #[test]
    fn euler_angles_recompose_to_the_same_rotation_in_every_order() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let m = rotation_from_euler(
                ORDERS[rng.gen_range(0..6)],
                [
                    rng.gen_range(-180.0..180.0),
                    rng.gen_range(-180.0..180.0),
                    rng.gen_range(-180.0..180.0),
                ],
            );
            for order in ORDERS {
                let back = rotation_from_euler(order, euler_from_rotation(order, &m));
                assert!(
                    max_diff(&m, &back) < 1e-12,
                    "{order:?}: {}",
                    max_diff(&m, &back)
                );
            }
        }
    }

    #[test]
    fn gimbal_lock_still_recomposes() {
        for order in ORDERS {
            for mid in [90.0, -90.0] {
                let m = rotation_from_euler(order, [33.0, mid, -71.0]);
                let back = rotation_from_euler(order, euler_from_rotation(order, &m));
                assert!(max_diff(&m, &back) < 1e-9, "{order:?} {mid}");
            }
        }
    }
}
