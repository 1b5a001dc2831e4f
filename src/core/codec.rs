//! The one binary encoding of everything the store keeps that is not JSON:
//! a clip's pose data, an embedding, an HMM, an index and its delta, and a
//! generation's header (its layout is `store::generations`'s). Each format
//! is a magic tag and a version followed by fields written with `Writer`
//! and read back with `Reader`: little-endian integers, IEEE-754 floats,
//! length-prefixed byte strings.
//!
//! `Reader` checks every read against the bytes left and every count
//! against what the rest could hold before anything is allocated for it, so
//! damaged or hostile bytes are a `CodecError` naming the offset, never a
//! panic or an unbounded allocation.

use std::borrow::Cow;

use crate::core::matrix::Rows;

/// Bytes that do not decode: what was wrong and at which byte.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} at byte {at}")]
pub struct CodecError {
    pub at: usize,
    pub what: Cow<'static, str>,
}

#[derive(Debug, Default)]
pub struct Writer(Vec<u8>);

impl Writer {
    pub fn with_capacity(n: usize) -> Writer {
        Writer(Vec::with_capacity(n))
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Bytes as they are, no length (a magic tag, a fixed-size field).
    pub fn raw(&mut self, b: &[u8]) {
        self.0.extend_from_slice(b);
    }
    pub fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    pub fn u16(&mut self, v: u16) {
        self.raw(&v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.raw(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.raw(&v.to_le_bytes());
    }
    /// A count or index as u64.
    pub fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    /// A count or index as u32: for formats whose counts the checked
    /// parameters bound far below `u32::MAX` (saturates otherwise, which
    /// decoding then refuses).
    pub fn usize32(&mut self, v: usize) {
        self.u32(u32::try_from(v).unwrap_or(u32::MAX));
    }
    pub fn f32(&mut self, v: f32) {
        self.raw(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.raw(&v.to_le_bytes());
    }
    /// Floats with no length (the reader knows how many).
    pub fn f64s(&mut self, v: &[f64]) {
        self.0.reserve(v.len() * 8);
        v.iter().for_each(|&x| self.f64(x));
    }
    pub fn f32s(&mut self, v: &[f32]) {
        self.0.reserve(v.len() * 4);
        v.iter().for_each(|&x| self.f32(x));
    }
    /// A u64 length, then the bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.usize(b.len());
        self.raw(b);
    }
    /// A u32 length, then the UTF-8 bytes.
    pub fn str32(&mut self, s: &str) {
        self.usize32(s.len());
        self.raw(s.as_bytes());
    }
    /// Rows and columns (u64 each), then the values row-major.
    pub fn rows(&mut self, r: &Rows) {
        self.usize(r.rows());
        self.usize(r.cols());
        self.f64s(r.as_slice());
    }
}

pub struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub fn new(b: &'a [u8]) -> Reader<'a> {
        Reader { b, pos: 0 }
    }

    /// An error at the current offset.
    pub fn error(&self, what: impl Into<Cow<'static, str>>) -> CodecError {
        CodecError {
            at: self.pos,
            what: what.into(),
        }
    }

    pub fn remaining(&self) -> usize {
        self.b.len() - self.pos
    }

    /// What is left, consumed.
    pub fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.pos..];
        self.pos = self.b.len();
        s
    }

    /// Refuses bytes left over: a format that ends must end here.
    pub fn finish(&self) -> Result<(), CodecError> {
        if self.remaining() == 0 {
            Ok(())
        } else {
            Err(self.error("trailing bytes"))
        }
    }

    pub fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        if n > self.remaining() {
            return Err(self.error("truncated"));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    /// The format's tag, refused (naming `what` the bytes should be) when
    /// it is another.
    pub fn magic(&mut self, magic: &[u8], what: &str) -> Result<(), CodecError> {
        let at = self.pos;
        if self.take(magic.len()).ok() != Some(magic) {
            return Err(CodecError {
                at,
                what: format!("not {what} (bad magic)").into(),
            });
        }
        Ok(())
    }

    pub fn array<const N: usize>(&mut self) -> Result<[u8; N], CodecError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    pub fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    pub fn u16(&mut self) -> Result<u16, CodecError> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    pub fn u32(&mut self) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    pub fn u64(&mut self) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    pub fn f32(&mut self) -> Result<f32, CodecError> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    pub fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_le_bytes(self.array()?))
    }

    /// A plain number written by `usize` (an index or a statistic, not a
    /// count of items that follow).
    pub fn value(&mut self) -> Result<usize, CodecError> {
        let v = self.u64()?;
        usize::try_from(v).map_err(|_| self.error("value does not fit"))
    }
    /// The same, written by `usize32`.
    pub fn value32(&mut self) -> Result<usize, CodecError> {
        let v = self.u32()?;
        usize::try_from(v).map_err(|_| self.error("value does not fit"))
    }

    /// A u64 count of items that follow, each at least `unit` bytes:
    /// refused when the rest cannot hold them, so a damaged count never
    /// drives an allocation.
    pub fn count(&mut self, unit: usize) -> Result<usize, CodecError> {
        let n = self.value()?;
        self.fits(n, unit)?;
        Ok(n)
    }
    /// The same, a u32 count.
    pub fn count32(&mut self, unit: usize) -> Result<usize, CodecError> {
        let n = self.value32()?;
        self.fits(n, unit)?;
        Ok(n)
    }

    /// Whether `n` items of `unit` bytes can follow.
    pub fn fits(&self, n: usize, unit: usize) -> Result<(), CodecError> {
        if n.checked_mul(unit.max(1))
            .is_none_or(|b| b > self.remaining())
        {
            return Err(self.error("count larger than the data"));
        }
        Ok(())
    }

    /// `n` floats (no length: the format knows how many).
    pub fn f64s(&mut self, n: usize) -> Result<Vec<f64>, CodecError> {
        self.fits(n, 8)?;
        let s = self.take(n * 8)?;
        Ok(s.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }
    /// `n` floats, refused if any is not finite.
    pub fn finite_f64s(&mut self, n: usize, what: &str) -> Result<Vec<f64>, CodecError> {
        let at = self.pos;
        let v = self.f64s(n)?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(CodecError {
                at,
                what: format!("{what}: non-finite value").into(),
            });
        }
        Ok(v)
    }
    pub fn f32s(&mut self, n: usize) -> Result<Vec<f32>, CodecError> {
        self.fits(n, 4)?;
        let s = self.take(n * 4)?;
        Ok(s.chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect())
    }

    /// Bytes written by `bytes`.
    pub fn bytes(&mut self) -> Result<&'a [u8], CodecError> {
        let n = self.count(1)?;
        self.take(n)
    }
    /// A string written by `str32`.
    pub fn str32(&mut self) -> Result<&'a str, CodecError> {
        let n = self.count32(1)?;
        let at = self.pos;
        std::str::from_utf8(self.take(n)?).map_err(|_| CodecError {
            at,
            what: "not UTF-8".into(),
        })
    }
    /// A matrix written by `rows`.
    pub fn rows(&mut self) -> Result<Rows, CodecError> {
        let rows = self.value()?;
        let cols = self.value()?;
        let n = rows
            .checked_mul(cols)
            .ok_or_else(|| self.error("matrix size overflows"))?;
        let data = self.f64s(n)?;
        Rows::new(data, cols).map_err(|e| self.error(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_written_reads_back_and_every_truncation_is_an_error() {
        let mut w = Writer::default();
        w.raw(b"TAG");
        w.u8(7);
        w.u16(300);
        w.u32(70_000);
        w.usize(1 << 40);
        w.usize32(12);
        w.f64(-0.5);
        w.f32(2.5);
        w.bytes(b"abc");
        w.str32("héllo");
        w.f64s(&[1.0, f64::NAN]);
        w.rows(&Rows::new(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3).unwrap());
        let bytes = w.into_bytes();
        let read = |b: &[u8]| -> Result<(), CodecError> {
            let mut r = Reader::new(b);
            r.magic(b"TAG", "a test")?;
            assert_eq!(r.u8()?, 7);
            assert_eq!(r.u16()?, 300);
            assert_eq!(r.u32()?, 70_000);
            assert_eq!(r.value()?, 1 << 40);
            assert_eq!(r.value32()?, 12);
            assert_eq!(r.f64()?, -0.5);
            assert_eq!(r.f32()?, 2.5);
            assert_eq!(r.bytes()?, b"abc");
            assert_eq!(r.str32()?, "héllo");
            let v = r.f64s(2)?;
            assert!(v[0] == 1.0 && v[1].is_nan());
            let m = r.rows()?;
            assert_eq!((m.rows(), m.cols(), m.as_slice()[5]), (2, 3, 6.0));
            r.finish()
        };
        read(&bytes).unwrap();
        for n in 0..bytes.len() {
            assert!(read(&bytes[..n]).is_err(), "{n} bytes");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(read(&longer).unwrap_err().what, "trailing bytes");
    }

    #[test]
    fn a_damaged_count_is_refused_before_anything_is_allocated() {
        let mut w = Writer::default();
        w.usize(usize::MAX / 2);
        w.raw(&[0; 16]);
        let bytes = w.into_bytes();
        let e = Reader::new(&bytes).count(8).unwrap_err();
        assert_eq!((e.at, &*e.what), (8, "count larger than the data"));
        assert!(Reader::new(&bytes).f64s(usize::MAX / 4).is_err());
        assert!(Reader::new(&bytes).rows().is_err());
        assert!(Reader::new(b"XYZ").magic(b"TAG", "a test").is_err());
        let mut w = Writer::default();
        w.f64s(&[1.0, f64::INFINITY]);
        let e = Reader::new(&w.into_bytes())
            .finite_f64s(2, "points")
            .unwrap_err();
        assert_eq!(e.what, "points: non-finite value");
    }
}
