//! Hand-vectorized block loops for the two dtypes that checkpoints are made of (bf16, f32).
//! Same lanes, same operations (no FMA), same reduction as `super::blocks`, so the sums are
//! bit-identical to the portable path; a test checks that on random bits.

use super::{Lanes, LANES};
use std::arch::x86_64::*;

/// Bytes ahead of the current position to prefetch.
const PREFETCH: usize = 2048;

#[target_feature(enable = "avx2")]
unsafe fn accumulate(
    ia: __m256i,
    ib: __m256i,
    eq: __m256i,
    m: &mut [__m256d; 2],
    q: &mut [__m256d; 2],
) {
    // Zero both sides where the bits are equal, so such an element adds exactly 0.
    let fa = _mm256_castsi256_ps(ia);
    let fam = _mm256_castsi256_ps(_mm256_andnot_si256(eq, ia));
    let fbm = _mm256_castsi256_ps(_mm256_andnot_si256(eq, ib));
    let a_lo = _mm256_cvtps_pd(_mm256_castps256_ps128(fa));
    let a_hi = _mm256_cvtps_pd(_mm256_extractf128_ps(fa, 1));
    let d_lo = _mm256_sub_pd(
        _mm256_cvtps_pd(_mm256_castps256_ps128(fbm)),
        _mm256_cvtps_pd(_mm256_castps256_ps128(fam)),
    );
    let d_hi = _mm256_sub_pd(
        _mm256_cvtps_pd(_mm256_extractf128_ps(fbm, 1)),
        _mm256_cvtps_pd(_mm256_extractf128_ps(fam, 1)),
    );
    m[0] = _mm256_add_pd(m[0], _mm256_mul_pd(d_lo, d_lo));
    m[1] = _mm256_add_pd(m[1], _mm256_mul_pd(d_hi, d_hi));
    q[0] = _mm256_add_pd(q[0], _mm256_mul_pd(a_lo, a_lo));
    q[1] = _mm256_add_pd(q[1], _mm256_mul_pd(a_hi, a_hi));
}

#[target_feature(enable = "avx2")]
unsafe fn lanes(identical: u64, m: [__m256d; 2], q: [__m256d; 2]) -> Lanes {
    let mut msq = [0f64; LANES];
    let mut bsq = [0f64; LANES];
    _mm256_storeu_pd(msq.as_mut_ptr(), m[0]);
    _mm256_storeu_pd(msq.as_mut_ptr().add(4), m[1]);
    _mm256_storeu_pd(bsq.as_mut_ptr(), q[0]);
    _mm256_storeu_pd(bsq.as_mut_ptr().add(4), q[1]);
    Lanes {
        identical,
        msq,
        bsq,
    }
}

/// Safety: AVX2 must be available; `a.len() == b.len()`, a multiple of 16.
#[target_feature(enable = "avx2")]
pub unsafe fn bf16_blocks(a: &[u8], b: &[u8]) -> Lanes {
    let mut m = [_mm256_setzero_pd(); 2];
    let mut q = [_mm256_setzero_pd(); 2];
    let mut eq_bits = 0u64;
    for (xa, xb) in a.chunks_exact(16).zip(b.chunks_exact(16)) {
        _mm_prefetch::<_MM_HINT_T0>(xa.as_ptr().wrapping_add(PREFETCH) as *const i8);
        _mm_prefetch::<_MM_HINT_T0>(xb.as_ptr().wrapping_add(PREFETCH) as *const i8);
        let va = _mm_loadu_si128(xa.as_ptr() as *const __m128i);
        let vb = _mm_loadu_si128(xb.as_ptr() as *const __m128i);
        let eq16 = _mm_cmpeq_epi16(va, vb);
        eq_bits += (_mm_movemask_epi8(eq16) as u32).count_ones() as u64;
        let ia = _mm256_slli_epi32(_mm256_cvtepu16_epi32(va), 16);
        let ib = _mm256_slli_epi32(_mm256_cvtepu16_epi32(vb), 16);
        accumulate(ia, ib, _mm256_cvtepi16_epi32(eq16), &mut m, &mut q);
    }
    // Two mask bits per 16-bit element.
    lanes(eq_bits / 2, m, q)
}

/// 16 bf16 elements per step: elements 0–7 of a step and then 8–15 go into the same eight
/// f64 lanes one after the other, which is the portable loop's order exactly.
/// Safety: AVX-512 F+BW must be available; `a.len() == b.len()`, a multiple of 16.
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn bf16_blocks_avx512(a: &[u8], b: &[u8]) -> Lanes {
    let mut m = _mm512_setzero_pd();
    let mut q = _mm512_setzero_pd();
    let mut identical = 0u64;
    let mut ca = a.chunks_exact(32);
    let mut cb = b.chunks_exact(32);
    for (xa, xb) in (&mut ca).zip(&mut cb) {
        // Prefetch ahead so memory and arithmetic overlap (a hint: no access happens).
        _mm_prefetch::<_MM_HINT_T0>(xa.as_ptr().wrapping_add(PREFETCH) as *const i8);
        _mm_prefetch::<_MM_HINT_T0>(xb.as_ptr().wrapping_add(PREFETCH) as *const i8);
        let va = _mm256_loadu_si256(xa.as_ptr() as *const __m256i);
        let vb = _mm256_loadu_si256(xb.as_ptr() as *const __m256i);
        let ia = _mm512_slli_epi32(_mm512_cvtepu16_epi32(va), 16);
        let ib = _mm512_slli_epi32(_mm512_cvtepu16_epi32(vb), 16);
        let eq: __mmask16 = _mm512_cmpeq_epi32_mask(ia, ib);
        identical += eq.count_ones() as u64;
        let ne = !eq;
        let iam = _mm512_maskz_mov_epi32(ne, ia);
        let ibm = _mm512_maskz_mov_epi32(ne, ib);
        let lo = |x: __m512i| _mm512_cvtps_pd(_mm256_castsi256_ps(_mm512_castsi512_si256(x)));
        let hi =
            |x: __m512i| _mm512_cvtps_pd(_mm256_castsi256_ps(_mm512_extracti64x4_epi64::<1>(x)));
        let (a_lo, a_hi) = (lo(ia), hi(ia));
        let d_lo = _mm512_sub_pd(lo(ibm), lo(iam));
        let d_hi = _mm512_sub_pd(hi(ibm), hi(iam));
        m = _mm512_add_pd(m, _mm512_mul_pd(d_lo, d_lo));
        m = _mm512_add_pd(m, _mm512_mul_pd(d_hi, d_hi));
        q = _mm512_add_pd(q, _mm512_mul_pd(a_lo, a_lo));
        q = _mm512_add_pd(q, _mm512_mul_pd(a_hi, a_hi));
    }
    let mut msq = [0f64; LANES];
    let mut bsq = [0f64; LANES];
    _mm512_storeu_pd(msq.as_mut_ptr(), m);
    _mm512_storeu_pd(bsq.as_mut_ptr(), q);
    let mut out = Lanes {
        identical,
        msq,
        bsq,
    };
    // A last odd block of 8 elements, lane by lane as the portable loop does it.
    let (ta, tb) = (ca.remainder(), cb.remainder());
    if !ta.is_empty() {
        let rest = super::blocks::<super::Bf16e>(ta, tb);
        out.identical += rest.identical;
        for j in 0..LANES {
            out.msq[j] += rest.msq[j];
            out.bsq[j] += rest.bsq[j];
        }
    }
    out
}

/// Safety: AVX2 must be available; `a.len() == b.len()`, a multiple of 32.
#[target_feature(enable = "avx2")]
pub unsafe fn f32_blocks(a: &[u8], b: &[u8]) -> Lanes {
    let mut m = [_mm256_setzero_pd(); 2];
    let mut q = [_mm256_setzero_pd(); 2];
    let mut identical = 0u64;
    for (xa, xb) in a.chunks_exact(32).zip(b.chunks_exact(32)) {
        _mm_prefetch::<_MM_HINT_T0>(xa.as_ptr().wrapping_add(PREFETCH) as *const i8);
        _mm_prefetch::<_MM_HINT_T0>(xb.as_ptr().wrapping_add(PREFETCH) as *const i8);
        let ia = _mm256_loadu_si256(xa.as_ptr() as *const __m256i);
        let ib = _mm256_loadu_si256(xb.as_ptr() as *const __m256i);
        let eq = _mm256_cmpeq_epi32(ia, ib);
        identical += (_mm256_movemask_ps(_mm256_castsi256_ps(eq)) as u32).count_ones() as u64;
        accumulate(ia, ib, eq, &mut m, &mut q);
    }
    lanes(identical, m, q)
}
