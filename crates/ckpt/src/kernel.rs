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
    /// The stored bits, in the narrowest integer (keeps the loop vectorizable).
    type Bits: Copy + PartialEq;
    fn bits(b: &[u8]) -> Self::Bits;
    fn value(bits: Self::Bits) -> f64;
}

macro_rules! int_elem {
    ($name:ident, $t:ty, $size:expr) => {
        struct $name;
        impl Elem for $name {
            const SIZE: usize = $size;
            type Bits = $t;
            #[inline(always)]
            fn bits(b: &[u8]) -> $t {
                <$t>::from_le_bytes(b[..$size].try_into().unwrap())
            }
            #[inline(always)]
            fn value(bits: $t) -> f64 {
                bits as f64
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
    type Bits = u16;
    #[inline(always)]
    fn bits(b: &[u8]) -> u16 {
        u16::from_le_bytes([b[0], b[1]])
    }
    #[inline(always)]
    fn value(bits: u16) -> f64 {
        f32::from_bits((bits as u32) << 16) as f64
    }
}

struct F16e;
impl Elem for F16e {
    const SIZE: usize = 2;
    type Bits = u16;
    #[inline(always)]
    fn bits(b: &[u8]) -> u16 {
        u16::from_le_bytes([b[0], b[1]])
    }
    #[inline(always)]
    fn value(bits: u16) -> f64 {
        f16_to_f32(bits) as f64
    }
}

struct F32e;
impl Elem for F32e {
    const SIZE: usize = 4;
    type Bits = u32;
    #[inline(always)]
    fn bits(b: &[u8]) -> u32 {
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    #[inline(always)]
    fn value(bits: u32) -> f64 {
        f32::from_bits(bits) as f64
    }
}

struct F64e;
impl Elem for F64e {
    const SIZE: usize = 8;
    type Bits = u64;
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
    type Bits = u8;
    #[inline(always)]
    fn bits(b: &[u8]) -> u8 {
        b[0]
    }
    #[inline(always)]
    fn value(bits: u8) -> f64 {
        // E5M2 is the top byte of an IEEE half.
        f16_to_f32((bits as u16) << 8) as f64
    }
}

struct F8E4M3e;
impl Elem for F8E4M3e {
    const SIZE: usize = 1;
    type Bits = u8;
    #[inline(always)]
    fn bits(b: &[u8]) -> u8 {
        b[0]
    }
    #[inline(always)]
    fn value(bits: u8) -> f64 {
        f8e4m3_to_f64(bits)
    }
}

struct Boole;
impl Elem for Boole {
    const SIZE: usize = 1;
    type Bits = u8;
    #[inline(always)]
    fn bits(b: &[u8]) -> u8 {
        b[0]
    }
    #[inline(always)]
    fn value(bits: u8) -> f64 {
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

/// Sums over the whole blocks of `LANES` elements, lane by lane.
struct Lanes {
    identical: u64,
    msq: [f64; LANES],
    bsq: [f64; LANES],
}

/// The portable block loop: lane j takes elements j, j + LANES, j + 2·LANES, …
#[inline(always)]
fn blocks<E: Elem>(a: &[u8], b: &[u8]) -> Lanes {
    let step = E::SIZE * LANES;
    let mut ident = [0u64; LANES];
    let mut msq = [0f64; LANES];
    let mut bsq = [0f64; LANES];
    for (xa, xb) in a.chunks_exact(step).zip(b.chunks_exact(step)) {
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
    Lanes {
        identical: ident.iter().sum(),
        msq,
        bsq,
    }
}

/// Adds the tail (fewer than `LANES` elements) and reduces the lanes in a fixed order.
#[inline(always)]
fn finish<E: Elem>(lanes: Lanes, tail_a: &[u8], tail_b: &[u8], elements: u64) -> Acc {
    let mut acc = Acc {
        elements,
        identical: lanes.identical,
        ..Acc::default()
    };
    for (xa, xb) in tail_a
        .chunks_exact(E::SIZE)
        .zip(tail_b.chunks_exact(E::SIZE))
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
    acc.moved_sq += pairwise(&lanes.msq);
    acc.base_sq += pairwise(&lanes.bsq);
    acc
}

fn pairwise(x: &[f64; LANES]) -> f64 {
    ((x[0] + x[1]) + (x[2] + x[3])) + ((x[4] + x[5]) + (x[6] + x[7]))
}

/// `a` and `b` split at the last whole block, with `block_fn` over the blocks.
#[inline(always)]
fn run_with<E: Elem>(a: &[u8], b: &[u8], block_fn: impl FnOnce(&[u8], &[u8]) -> Lanes) -> Acc {
    debug_assert_eq!(a.len(), b.len());
    debug_assert_eq!(a.len() % E::SIZE, 0);
    let whole = a.len() / (E::SIZE * LANES) * (E::SIZE * LANES);
    let lanes = block_fn(&a[..whole], &b[..whole]);
    finish::<E>(lanes, &a[whole..], &b[whole..], (a.len() / E::SIZE) as u64)
}

fn run<E: Elem>(a: &[u8], b: &[u8]) -> Acc {
    run_with::<E>(a, b, blocks::<E>)
}

// Hand-vectorized block loops for bf16 and f32, bit-identical to `blocks` (kernel/x86.rs).
#[cfg(target_arch = "x86_64")]
mod x86;

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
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
        Dtype::BF16 if has_avx512() => {
            // SAFETY: AVX-512 F+BW checked; run_with passes whole 16-byte blocks of equal length.
            #[cfg(target_arch = "x86_64")]
            return run_with::<Bf16e>(a, b, |x, y| unsafe { x86::bf16_blocks_avx512(x, y) });
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!()
        }
        Dtype::BF16 if has_avx2() => {
            // SAFETY: AVX2 checked; run_with passes whole 16-byte blocks of equal length.
            #[cfg(target_arch = "x86_64")]
            return run_with::<Bf16e>(a, b, |x, y| unsafe { x86::bf16_blocks(x, y) });
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!()
        }
        Dtype::BF16 => run::<Bf16e>(a, b),
        Dtype::U32 => run::<U32e>(a, b),
        Dtype::I32 => run::<I32e>(a, b),
        Dtype::F32 if has_avx2() => {
            // SAFETY: AVX2 checked; run_with passes whole 32-byte blocks of equal length.
            #[cfg(target_arch = "x86_64")]
            return run_with::<F32e>(a, b, |x, y| unsafe { x86::f32_blocks(x, y) });
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!()
        }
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
            (0x3555, 1365.0 / 4096.0),
            (0x7bff, 65504.0),
            (0x0001, 1.0 / 16_777_216.0),
            (0x03ff, 1023.0 / 16_777_216.0),
            (0x0400, 1.0 / 16_384.0),
            (0x8000, -0.0),
            (0x7c00, f32::INFINITY),
            (0xfc00, f32::NEG_INFINITY),
        ] {
            let got = f16_to_f32(bits);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "{bits:#06x}: {got} vs {want}"
            );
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

    fn same(x: f64, y: f64) -> bool {
        x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan())
    }

    fn splitmix(mut x: u64) -> u64 {
        x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        x ^ (x >> 31)
    }

    /// Two byte runs of `len` `dtype` elements from random bits (NaN, ∞, subnormals, signed
    /// zeros included) or, with `finite`, finite values over 2^-30..2^10; a quarter of the
    /// elements equal in both.
    #[cfg(target_arch = "x86_64")]
    fn random_pair(case: usize, len: usize, dtype: Dtype, finite: bool) -> (Vec<u8>, Vec<u8>) {
        let size = dtype.size();
        let mut a = vec![0u8; len * size];
        let mut b = vec![0u8; len * size];
        for i in 0..len * size {
            let h = splitmix((case as u64) << 32 | i as u64);
            a[i] = h as u8;
            b[i] = (h >> 8) as u8;
        }
        if finite {
            // Finite values over 2^-30..2^10, so that even bf16 squares do not sum
            // exactly in f64 and any change of summation order shows.
            for e in 0..len {
                let h = splitmix((case as u64) << 40 | e as u64);
                let scale = 2f32.powi((splitmix(h) % 41) as i32 - 30);
                for (buf, x) in [(&mut a, h as u32), (&mut b, (h >> 32) as u32)] {
                    let v = ((x as f32 / u32::MAX as f32 - 0.5) * scale)
                        .to_bits()
                        .to_le_bytes();
                    buf[e * size..(e + 1) * size].copy_from_slice(&v[4 - size..]);
                }
            }
        }
        for e in 0..len {
            if splitmix(e as u64 + 99) & 3 == 0 {
                let r = e * size..(e + 1) * size;
                let copy = a[r.clone()].to_vec();
                b[r].copy_from_slice(&copy);
            }
        }
        (a, b)
    }

    /// The portable loop's sums and every hand-vectorized loop's this CPU has for `dtype`.
    #[cfg(target_arch = "x86_64")]
    fn portable_and_fast(dtype: Dtype, a: &[u8], b: &[u8]) -> (Acc, Vec<Acc>) {
        // SAFETY: the caller asserted AVX2; AVX-512 only used where detected.
        match dtype {
            Dtype::BF16 => {
                let mut fast = vec![run_with::<Bf16e>(a, b, |x, y| unsafe {
                    x86::bf16_blocks(x, y)
                })];
                if has_avx512() {
                    fast.push(run_with::<Bf16e>(a, b, |x, y| unsafe {
                        x86::bf16_blocks_avx512(x, y)
                    }));
                }
                (run::<Bf16e>(a, b), fast)
            }
            _ => (
                run::<F32e>(a, b),
                vec![run_with::<F32e>(a, b, |x, y| unsafe {
                    x86::f32_blocks(x, y)
                })],
            ),
        }
    }

    /// The AVX2 loops must give the portable loop's sums bit for bit: random bits (NaN, ∞,
    /// subnormals, signed zeros included), a quarter of the elements equal, odd lengths.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_kernels_match_the_portable_loop_bit_for_bit() {
        assert!(
            has_avx2(),
            "this CPU has no AVX2, so the AVX2 kernels cannot be checked here"
        );
        for (case, len) in [0usize, 7, 8, 9, 1000, 4099].into_iter().enumerate() {
            for (dtype, finite) in [
                (Dtype::BF16, false),
                (Dtype::BF16, true),
                (Dtype::F32, false),
                (Dtype::F32, true),
            ] {
                let (a, b) = random_pair(case, len, dtype, finite);
                let (slow, fast) = portable_and_fast(dtype, &a, &b);
                fast.iter()
                    .chain([compare(dtype, &a, &b)].iter())
                    .for_each(|fast| {
                        assert_eq!(
                            (fast.elements, fast.identical),
                            (slow.elements, slow.identical)
                        );
                        assert!(
                            same(fast.moved_sq, slow.moved_sq),
                            "{dtype} {len}: {fast:?} {slow:?}"
                        );
                        assert!(
                            same(fast.base_sq, slow.base_sq),
                            "{dtype} {len}: {fast:?} {slow:?}"
                        );
                        if finite {
                            assert_eq!(fast, &slow, "{dtype} {len}");
                            assert!(len < 8 || fast.base_sq.is_finite() && fast.base_sq > 0.0);
                        }
                    });
            }
        }
    }

    /// Summation order, pinned: lane 0 sees 1, 1, 1, 2^54 in element order. In that order the
    /// sum is 3 + 2^54 = 2^54 + 4 (rounded up); adding the last two first would give 2^54.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn dispatched_kernels_sum_each_lane_in_element_order() {
        let mut v = [0f32; 32];
        (v[0], v[8], v[16], v[24]) = (1.0, 1.0, 1.0, 2f32.powi(27));
        let zeros = vec![0u8; 64];
        let vals: Vec<u8> = v
            .iter()
            .flat_map(|x| ((x.to_bits() >> 16) as u16).to_le_bytes())
            .collect();
        let want = 2f64.powi(54) + 4.0;
        let base = compare(Dtype::BF16, &vals, &vals);
        let moved = compare(Dtype::BF16, &zeros, &vals);
        assert_eq!((base.base_sq, moved.moved_sq), (want, want));
        let f32s: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        assert_eq!(compare(Dtype::F32, &f32s, &f32s).base_sq, want);
        assert_eq!(compare(Dtype::F32, &[0u8; 128], &f32s).moved_sq, want);
    }

    /// Finite bf16 values, so the sums are numbers and the dispatched kernel must agree exactly.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn dispatched_bf16_kernel_equals_the_portable_loop_on_finite_values() {
        let a: Vec<u8> = (0..4099u64)
            .flat_map(|i| ((splitmix(i) as u16 & 0x3fff) | 0x3c00).to_le_bytes())
            .collect();
        let mut b = a.clone();
        for i in (0..b.len()).step_by(14) {
            b[i] ^= 3;
        }
        let (fast, slow) = (compare(Dtype::BF16, &a, &b), run::<Bf16e>(&a, &b));
        assert!(fast.moved_sq > 0.0 && fast.moved_sq.is_finite());
        assert_eq!(fast, slow);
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
