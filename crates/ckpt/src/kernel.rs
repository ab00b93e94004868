//! The element-by-element comparison kernel: over two equal-length byte slices of one dtype,
//! count bit-identical elements and accumulate ‖B − A‖² and ‖A‖² in f64.
//!
//! Elements are compared by their bits, so NaN payloads and signed zeros count as they are
//! stored. An element whose bits are equal contributes exactly 0 to ‖B − A‖² (even NaN or ∞).
//! The loop keeps `LANES` independent accumulators so the compiler can vectorize it; sums are
//! therefore not in element order, but a given chunk is always summed the same way.

use crate::st::Dtype;

/// Partial sums over a run of elements.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Acc {
    pub elements: u64,
    pub identical: u64,
    pub moved_sq: f64,
    pub base_sq: f64,
}

impl Acc {
    pub fn add(&mut self, o: &Acc) {
        self.elements += o.elements;
        self.identical += o.identical;
        self.moved_sq += o.moved_sq;
        self.base_sq += o.base_sq;
    }
}

trait Elem {
    const SIZE: usize;
    fn bits(b: &[u8]) -> u64;
    fn value(bits: u64) -> f64;
}

macro_rules! int_elem {
    ($name:ident, $t:ty, $size:expr) => {
        struct $name;
        impl Elem for $name {
            const SIZE: usize = $size;
            #[inline(always)]
            fn bits(b: &[u8]) -> u64 {
                let mut a = [0u8; 8];
                a[..$size].copy_from_slice(&b[..$size]);
                u64::from_le_bytes(a)
            }
            #[inline(always)]
            fn value(bits: u64) -> f64 {
                <$t>::from_le_bytes(bits.to_le_bytes()[..$size].try_into().unwrap()) as f64
            }
        }
    };
}
int_elem!(U8e, u8, 1);
int_elem!(I8e, i8, 1);
int_elem!(U16e, u16, 2);
int_elem!(I16e, i16, 2);
int_elem!(U32e, u32, 4);
int_elem!(I32e, i32, 4);
int_elem!(U64e, u64, 8);
int_elem!(I64e, i64, 8);

struct Bf16e;
impl Elem for Bf16e {
    const SIZE: usize = 2;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        u16::from_le_bytes([b[0], b[1]]) as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        f32::from_bits((bits as u32) << 16) as f64
    }
}

struct F16e;
impl Elem for F16e {
    const SIZE: usize = 2;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        u16::from_le_bytes([b[0], b[1]]) as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        f16_to_f32(bits as u16) as f64
    }
}

struct F32e;
impl Elem for F32e {
    const SIZE: usize = 4;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        f32::from_bits(bits as u32) as f64
    }
}

struct F64e;
impl Elem for F64e {
    const SIZE: usize = 8;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        u64::from_le_bytes(b[..8].try_into().unwrap())
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        f64::from_bits(bits)
    }
}

struct F8E5M2e;
impl Elem for F8E5M2e {
    const SIZE: usize = 1;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        b[0] as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        // E5M2 is the top byte of an IEEE half.
        f16_to_f32((bits as u16) << 8) as f64
    }
}

struct F8E4M3e;
impl Elem for F8E4M3e {
    const SIZE: usize = 1;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        b[0] as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        f8e4m3_to_f64(bits as u8)
    }
}

struct Boole;
impl Elem for Boole {
    const SIZE: usize = 1;
    #[inline(always)]
    fn bits(b: &[u8]) -> u64 {
        b[0] as u64
    }
    #[inline(always)]
    fn value(bits: u64) -> f64 {
        (bits != 0) as u8 as f64
    }
}

/// IEEE binary16 to binary32, exact (NaN payloads carried into the high mantissa bits).
#[inline(always)]
pub fn f16_to_f32(h: u16) -> f32 {
    let h = h as u32;
    let sign = (h & 0x8000) << 16;
    let exp = (h >> 10) & 0x1f;
    let man = h & 0x3ff;
    if exp == 0x1f {
        f32::from_bits(sign | 0x7f80_0000 | (man << 13))
    } else if exp == 0 {
        // Zero and subnormals: man × 2^-24, exact in f32.
        let v = man as f32 * (1.0 / 16_777_216.0);
        if sign != 0 {
            -v
        } else {
            v
        }
    } else {
        f32::from_bits(sign | ((exp + 112) << 23) | (man << 13))
    }
}

/// OCP FP8 E4M3 ("fn" variant: no infinities, S.1111.111 is NaN), exact.
pub fn f8e4m3_to_f64(b: u8) -> f64 {
    let sign = if b & 0x80 != 0 { -1.0 } else { 1.0 };
    let exp = ((b >> 3) & 0xf) as i32;
    let man = (b & 0x7) as f64;
    if exp == 0xf && b & 0x7 == 0x7 {
        f64::NAN
    } else if exp == 0 {
        sign * man * 2f64.powi(-9)
    } else {
        sign * (1.0 + man / 8.0) * 2f64.powi(exp - 7)
    }
}

const LANES: usize = 8;

#[inline(always)]
fn run<E: Elem>(a: &[u8], b: &[u8]) -> Acc {
    debug_assert_eq!(a.len(), b.len());
    debug_assert_eq!(a.len() % E::SIZE, 0);
    let step = E::SIZE * LANES;
    let mut ident = [0u64; LANES];
    let mut msq = [0f64; LANES];
    let mut bsq = [0f64; LANES];
    let mut ca = a.chunks_exact(step);
    let mut cb = b.chunks_exact(step);
    for (xa, xb) in (&mut ca).zip(&mut cb) {
        for j in 0..LANES {
            let ua = E::bits(&xa[j * E::SIZE..]);
            let ub = E::bits(&xb[j * E::SIZE..]);
            let eq = ua == ub;
            let va = E::value(ua);
            let vb = E::value(ub);
            let d = if eq { 0.0 } else { vb - va };
            ident[j] += eq as u64;
            msq[j] += d * d;
            bsq[j] += va * va;
        }
    }
    let mut acc = Acc {
        elements: (a.len() / E::SIZE) as u64,
        ..Acc::default()
    };
    for (xa, xb) in ca
        .remainder()
        .chunks_exact(E::SIZE)
        .zip(cb.remainder().chunks_exact(E::SIZE))
    {
        let ua = E::bits(xa);
        let ub = E::bits(xb);
        let va = E::value(ua);
        if ua == ub {
            acc.identical += 1;
        } else {
            let d = E::value(ub) - va;
            acc.moved_sq += d * d;
        }
        acc.base_sq += va * va;
    }
    acc.identical += ident.iter().sum::<u64>();
    acc.moved_sq += pairwise(&msq);
    acc.base_sq += pairwise(&bsq);
    acc
}

fn pairwise(x: &[f64; LANES]) -> f64 {
    ((x[0] + x[1]) + (x[2] + x[3])) + ((x[4] + x[5]) + (x[6] + x[7]))
}

/// Compares two equal-length runs of `dtype` elements (little-endian bytes).
pub fn compare(dtype: Dtype, a: &[u8], b: &[u8]) -> Acc {
    assert_eq!(a.len(), b.len(), "kernel inputs differ in length");
    match dtype {
        Dtype::Bool => run::<Boole>(a, b),
        Dtype::U8 => run::<U8e>(a, b),
        Dtype::I8 => run::<I8e>(a, b),
        Dtype::F8E4M3 => run::<F8E4M3e>(a, b),
        Dtype::F8E5M2 => run::<F8E5M2e>(a, b),
        Dtype::U16 => run::<U16e>(a, b),
        Dtype::I16 => run::<I16e>(a, b),
        Dtype::F16 => run::<F16e>(a, b),
        Dtype::BF16 => run::<Bf16e>(a, b),
        Dtype::U32 => run::<U32e>(a, b),
        Dtype::I32 => run::<I32e>(a, b),
        Dtype::F32 => run::<F32e>(a, b),
        Dtype::U64 => run::<U64e>(a, b),
        Dtype::I64 => run::<I64e>(a, b),
        Dtype::F64 => run::<F64e>(a, b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_decoding_matches_known_values() {
        for (bits, want) in [
            (0x3c00u16, 1.0f32),
            (0xc000, -2.0),
            (0x3555, 0.333_251_95),
            (0x7bff, 65504.0),
            (0x0001, 5.960_464_5e-8),
            (0x03ff, 6.097_555_2e-5),
            (0x0400, 6.103_515_6e-5),
            (0x8000, -0.0),
            (0x7c00, f32::INFINITY),
            (0xfc00, f32::NEG_INFINITY),
        ] {
            let got = f16_to_f32(bits);
            assert_eq!(got.to_bits(), want.to_bits(), "{bits:#06x}: {got} vs {want}");
        }
        assert!(f16_to_f32(0x7e01).is_nan());
    }

    #[test]
    fn f8_decoding_matches_the_ocp_tables() {
        assert_eq!(f8e4m3_to_f64(0x38), 1.0);
        assert_eq!(f8e4m3_to_f64(0x7e), 448.0);
        assert_eq!(f8e4m3_to_f64(0x01), 2f64.powi(-9));
        assert!(f8e4m3_to_f64(0x7f).is_nan());
        assert_eq!(F8E5M2e::value(0x3c), 1.0);
        assert_eq!(F8E5M2e::value(0x7b), 57344.0);
    }

    #[test]
    fn remainder_and_lanes_agree_with_a_plain_loop() {
        // 21 f32 elements: two full 8-lane blocks and a 5-element remainder.
        let a: Vec<f32> = (0..21).map(|i| i as f32 * 0.5 - 3.0).collect();
        let mut b = a.clone();
        b[3] += 1.0;
        b[17] = -b[17];
        b[20] += 0.25;
        let ab: Vec<u8> = a.iter().flat_map(|x| x.to_le_bytes()).collect();
        let bb: Vec<u8> = b.iter().flat_map(|x| x.to_le_bytes()).collect();
        let acc = compare(Dtype::F32, &ab, &bb);
        assert_eq!(acc.elements, 21);
        assert_eq!(acc.identical, 18);
        let d17 = 2.0 * (17.0 * 0.5 - 3.0f64);
        assert_eq!(acc.moved_sq, 1.0 + d17 * d17 + 0.0625);
        let base: f64 = a.iter().map(|&x| (x as f64) * (x as f64)).sum();
        assert_eq!(acc.base_sq, base);
    }
}
