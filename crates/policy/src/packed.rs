//! The sampler's small matmuls with their weights packed once per call (MKL's packed GEMM).
//!
//! A sampler call runs K steps of a 16-row block through the same four weight matrices. libtorch
//! hands each `linear` to MKL's `sgemm`, which copies ("packs") the weight into its kernel's
//! layout on every call: at 16 rows that copy is about a seventh of the sampler's time
//! (`mkl_blas_*_sgemm_scopy_*` in `perf`). MKL's `cblas_sgemm_pack` / `cblas_sgemm_compute` do the
//! packing once and reuse it for the K steps.
//!
//! The packed product must be the very numbers libtorch's `addmm` gives, or a scan would depend
//! on which path ran and `replay_blocked` (with gradients, through libtorch) would no longer
//! reproduce what the sampler recorded. So a shape is used packed only after a check, once per
//! process and shape, that the two agree bit for bit on random inputs (MKL's kernel choice
//! depends on the shape and the processor, not on the values); otherwise libtorch runs it. The
//! functions are looked up in the loaded libtorch at run time: a libtorch without MKL runs
//! everything through libtorch.

use std::collections::HashMap;
use std::ffi::{c_int, c_void};
use std::sync::{Mutex, OnceLock};

use tch::{Device, Kind, Tensor};

// mkl_cblas.h (LP64: MKL_INT is 32-bit).
const ROW_MAJOR: c_int = 101;
const NO_TRANS: c_int = 111;
const TRANS: c_int = 112;
const PACKED: c_int = 151;
const B_MATRIX: c_int = 162;

type PackGetSize = unsafe extern "C" fn(c_int, c_int, c_int, c_int) -> usize;
type Pack = unsafe extern "C" fn(
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    f32,
    *const f32,
    c_int,
    *mut f32,
);
type Compute = unsafe extern "C" fn(
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    *const f32,
    c_int,
    *const f32,
    c_int,
    f32,
    *mut f32,
    c_int,
);

struct Mkl {
    get_size: PackGetSize,
    pack: Pack,
    compute: Compute,
}

/// MKL's packed-GEMM entry points in the loaded libtorch, if it has them.
fn mkl() -> Option<&'static Mkl> {
    static MKL: OnceLock<Option<Mkl>> = OnceLock::new();
    MKL.get_or_init(|| {
        let find = |name: &[u8]| {
            // SAFETY: `name` is NUL-terminated; RTLD_DEFAULT searches the loaded objects.
            let p = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr().cast()) };
            (!p.is_null()).then_some(p)
        };
        let (g, p, c) = (
            find(b"cblas_sgemm_pack_get_size\0")?,
            find(b"cblas_sgemm_pack\0")?,
            find(b"cblas_sgemm_compute\0")?,
        );
        // SAFETY: the symbols are MKL's, with the signatures of mkl_cblas.h.
        unsafe {
            Some(Mkl {
                get_size: std::mem::transmute::<*mut c_void, PackGetSize>(g),
                pack: std::mem::transmute::<*mut c_void, Pack>(p),
                compute: std::mem::transmute::<*mut c_void, Compute>(c),
            })
        }
    })
    .as_ref()
}

/// `x·Wᵀ` for `m`-row `x` with `W` (`[n, k]`, f32) packed once: [`PackedLinear::addmm`] is
/// libtorch's `init.addmm(x, Wᵀ)`.
#[derive(Debug)]
pub struct PackedLinear {
    buf: Tensor,
    m: i64,
    n: i64,
    k: i64,
}

impl PackedLinear {
    /// Packs `weight` (`[n, k]`) for products with exactly `m` rows, or `None` when this shape
    /// runs through libtorch (no MKL, not f32 on the CPU, or packed ≠ libtorch here).
    pub fn new(weight: &Tensor, m: i64) -> Option<Self> {
        if weight.kind() != Kind::Float || weight.device() != Device::Cpu || weight.dim() != 2 {
            return None;
        }
        let (n, k) = (weight.size()[0], weight.size()[1]);
        if !agrees_with_libtorch(m, n, k) {
            return None;
        }
        Self::pack(weight, m)
    }

    fn pack(weight: &Tensor, m: i64) -> Option<Self> {
        let f = mkl()?;
        let (n, k) = (weight.size()[0], weight.size()[1]);
        let w = weight.detach().contiguous();
        let int = |v: i64| c_int::try_from(v).ok();
        let (mi, ni, ki) = (int(m)?, int(n)?, int(k)?);
        // SAFETY: plain size query.
        let bytes = unsafe { (f.get_size)(B_MATRIX, mi, ni, ki) };
        let buf = Tensor::empty([(bytes / 4 + 1) as i64], (Kind::Float, Device::Cpu));
        // SAFETY: `w` is a contiguous f32 [n, k] (row-major, ld k), read as Bᵀ; `buf` holds at
        // least the bytes MKL asked for.
        unsafe {
            (f.pack)(
                ROW_MAJOR,
                B_MATRIX,
                TRANS,
                mi,
                ni,
                ki,
                1.0,
                w.data_ptr() as *const f32,
                ki,
                buf.data_ptr() as *mut f32,
            )
        };
        Some(PackedLinear { buf, m, n, k })
    }

    /// `init + x·Wᵀ` (`init` `[m, n]` or broadcastable to it, e.g. a bias; `x` `[m, k]`, f32),
    /// the numbers of libtorch's `init.addmm(x, Wᵀ)`: `init` copied into a fresh result, then one
    /// GEMM with β = 1.
    pub fn addmm(&self, init: &Tensor, x: &Tensor) -> Tensor {
        let f = mkl().expect("a PackedLinear exists only where MKL does");
        // Each libtorch call costs about a microsecond at 16 rows: skip the ones that would
        // return their input.
        let x = if x.is_contiguous() {
            x.shallow_clone()
        } else {
            x.contiguous()
        };
        assert_eq!(x.size(), [self.m, self.k], "PackedLinear::addmm: x");
        let out = if init.size() == [self.m, self.n] {
            init.copy()
        } else {
            init.expand([self.m, self.n], false).copy()
        };
        // SAFETY: `x` is a contiguous f32 [m, k]; `out` a fresh contiguous f32 [m, n]; `buf` was
        // packed for (m, n, k).
        unsafe {
            (f.compute)(
                ROW_MAJOR,
                NO_TRANS,
                PACKED,
                self.m as c_int,
                self.n as c_int,
                self.k as c_int,
                x.data_ptr() as *const f32,
                self.k as c_int,
                self.buf.data_ptr() as *const f32,
                self.n as c_int,
                1.0,
                out.data_ptr() as *mut f32,
                self.n as c_int,
            )
        };
        out
    }
}

/// Whether packed products of this shape equal libtorch's `addmm` bit for bit in this process
/// (checked once per shape on random inputs, under the current intra-op thread count).
fn agrees_with_libtorch(m: i64, n: i64, k: i64) -> bool {
    /// (m, n, k, intra-op threads) → agrees.
    type Seen = Mutex<HashMap<(i64, i64, i64, i32), bool>>;
    static SEEN: OnceLock<Seen> = OnceLock::new();
    let key = (m, n, k, tch::get_num_threads());
    let seen = SEEN.get_or_init(Default::default);
    if let Some(&ok) = seen.lock().expect("packed shapes").get(&key) {
        return ok;
    }
    let ok = tch::no_grad(|| {
        let opts = (Kind::Float, Device::Cpu);
        // Values from a fixed recurrence, not libtorch's global generator (which runs may use).
        let fill = |len: i64, salt: i64| {
            let i = Tensor::arange(len, opts);
            ((&i * 0.618_034 + salt as f64).sin() * 1.7).view([-1])
        };
        let w = fill(n * k, 1).view([n, k]);
        let x = fill(m * k, 2).view([m, k]);
        let b = fill(n, 3);
        let Some(p) = PackedLinear::pack(&w, m) else {
            return false;
        };
        let ours = p.addmm(&b, &x);
        let theirs = b.addmm(&x, &w.tr());
        let ours_rows = p.addmm(&theirs, &x);
        ours.equal(&theirs) && ours_rows.equal(&theirs.addmm(&x, &w.tr()))
    });
    seen.lock().expect("packed shapes").insert(key, ok);
    ok
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_products_are_libtorchs_numbers_or_are_not_used() {
        let opts = (Kind::Float, Device::Cpu);
        tch::manual_seed(7);
        for (m, n, k) in [(16, 256, 32), (16, 256, 256), (16, 32, 256), (5, 64, 48)] {
            let w = Tensor::randn([n, k], opts);
            let x = Tensor::randn([m, k], opts);
            let b = Tensor::randn([n], opts);
            match PackedLinear::new(&w, m) {
                Some(p) => {
                    assert!(
                        p.addmm(&b, &x).equal(&x.linear(&w, Some(&b))),
                        "{m}×{n}×{k}"
                    );
                    let init = Tensor::randn([m, n], opts);
                    assert!(p.addmm(&init, &x).equal(&init.addmm(&x, &w.tr())));
                }
                None => assert!(mkl().is_none() || !agrees_with_libtorch(m, n, k)),
            }
        }
        assert!(
            PackedLinear::new(&Tensor::ones([4, 4], (Kind::BFloat16, Device::Cpu)), 4).is_none()
        );
    }
}
