//! The exact fast path for plain decimals, the values mocap files are
//! made of.

/// Exact powers of ten in f64 (10^22 is the last one that is).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The fast path for the values mocap files are made of, `-12.345678`: an
/// optional minus, digits, an optional fraction, then a separator or the end.
/// Returns the correctly rounded `f32` and the bytes used, or `None` to send
/// anything else (exponents, `+`, `inf`, long mantissas, ties) to
/// `fast_float2`.
///
/// Why not `fast_float2` for everything: its exact fast path for `f32` needs
/// the mantissa below 2^24, and `80.036700` is 8 digits, so most values took
/// its slower Eisel-Lemire path. Here the mantissa (below 2^53) and the power
/// of ten (at most 10^22) are exact in `f64`, so `m / 10^k` is the correctly
/// rounded `f64` of the decimal. Rounding that to `f32` is correct unless the
/// `f64` sits exactly on a midpoint between two `f32`s (then the decimal may
/// have been just off it, and the tie would be broken blindly): that case,
/// and magnitudes outside the normal `f32` range, fall back.
#[inline(always)]
pub(super) fn plain_decimal(s: &[u8]) -> Option<(f32, usize)> {
    let negative = s.first() == Some(&b'-');
    let mut i = usize::from(negative);
    let mut mantissa: u64 = 0;
    // Wraps past 19 digits, which are sent to fast_float2 below.
    let mut digits_from = |i: &mut usize| {
        let from = *i;
        while let Some(&b) = s.get(*i)
            && b.is_ascii_digit()
        {
            mantissa = mantissa.wrapping_mul(10).wrapping_add(u64::from(b - b'0'));
            *i += 1;
        }
        *i - from
    };
    let mut digits = digits_from(&mut i);
    let mut scale = 0;
    if s.get(i) == Some(&b'.') {
        i += 1;
        scale = digits_from(&mut i);
        digits += scale;
    }
    if !matches!(s.get(i), None | Some(b' ' | b'\t' | b'\r' | b'\n')) {
        return None;
    }
    // 19 digits always fit in a u64; longer ones go to fast_float2.
    if digits == 0 || digits > 19 || mantissa > (1 << 53) {
        return None;
    }
    let q = mantissa as f64 / *POW10.get(scale)?;
    if mantissa != 0 {
        // Normal f32 range only, and not on an f32 rounding midpoint: the 29
        // low mantissa bits an f64 has beyond an f32 are exactly 100...0.
        if !(1e-37..1e38).contains(&q) || q.to_bits() & ((1 << 29) - 1) == 1 << 28 {
            return None;
        }
    }
    // Checked above: exact integer, normal range, no tie; `as` rounds to
    // nearest.
    let x = q as f32;
    Some((if negative { -x } else { x }, i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plain_decimal_fast_path_agrees_with_fast_float_bit_for_bit() {
        let samples = [
            "0",
            "-0",
            "0.0",
            "-0.000000",
            "80.036700",
            "-4.153310",
            "0.000005",
            "1.",
            ".5",
            "-.25",
            "123456789012345678",
            "16777217",
            "33554431",
            "0.1",
            "3.4028234",
            "1.17549435",
            "999999999999999",
            "0.000001",
        ];
        for s in samples {
            let fast = plain_decimal(s.as_bytes()).map(|(v, n)| (v.to_bits(), n));
            let reference = fast_float2::parse::<f32, _>(s)
                .ok()
                .map(|v| (v.to_bits(), s.len()));
            if let Some(f) = fast {
                assert_eq!(Some(f), reference, "{s}");
            }
        }
        assert!(plain_decimal(b"1e-007").is_none());
        // Past 19 digits the mantissa has wrapped: never a value.
        assert!(plain_decimal(b"18446744073709551617").is_none());
        assert!(plain_decimal(b"0.0000000000000000000001").is_none());
        assert!(plain_decimal(b"+1").is_none());
        assert!(plain_decimal(b"1.2.3").is_none());
        assert!(plain_decimal(b"-").is_none());
        assert_eq!(plain_decimal(b"12.5 7"), Some((12.5, 4)));
    }

    #[test]
    fn the_fast_path_matches_fast_float_on_many_random_decimals() {
        // A deterministic LCG walk over mantissas and scales, including
        // the 8- and 9-digit values where f32 ties are most likely.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..200_000 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let digits = 1 + (x >> 60) as u32 % 16;
            let m = (x >> 8) % 10u64.pow(digits);
            let k = (x >> 4) as usize % (digits as usize + 1);
            let text = format!("{m:0width$}", width = k + 1);
            let (int, frac) = text.split_at(text.len() - k);
            let s = if k == 0 {
                int.to_owned()
            } else {
                format!("{int}.{frac}")
            };
            let reference = fast_float2::parse::<f32, _>(&s).map(f32::to_bits).ok();
            if let Some((v, n)) = plain_decimal(s.as_bytes()) {
                assert_eq!(Some(v.to_bits()), reference, "{s}");
                assert_eq!(n, s.len());
            }
        }
    }
}
