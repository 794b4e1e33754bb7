//! The same numbers on every x86-64 CPU: what the run computes with, and why it cannot vary.
//!
//! Three things in a process chose code by the CPU they run on (docs/NUMERICS.md has the
//! measurements):
//! 1. OpenBLAS picked its kernels at load time. The workspace now links the reference BLAS and
//!    LAPACK statically instead (`common/build.rs`): one code path.
//! 2. glibc's libm has FMA variants of `sin`, `cos`, `exp`, `log`, `pow`, `atan2` and others,
//!    chosen at load time; they differ from the plain ones by an ulp in about 0.07% of results,
//!    and the closed loop amplifies an ulp into a different trajectory. This module defines
//!    those C functions itself, on the pure-Rust `libm` crate, so every caller in the process
//!    (our code, nalgebra, clarabel's 3x3 eigen solver, the reference LAPACK) gets the same
//!    bits on every CPU: an executable's own definition takes precedence over a shared
//!    library's.
//! 3. nalgebra's products of dynamic matrices larger than 5x5 went through `matrixmultiply`,
//!    which detects AVX/FMA at run time. nalgebra is built without `std` (features `alloc` and
//!    `libm`), which leaves `matrixmultiply` out: every product is nalgebra's own loop.
//!
//! [`ensure_linked`] is called before every solve and by the plant, so the linker always takes
//! this module's definitions; the numerics test checks the binaries import none of them.

use serde::{Deserialize, Serialize};

macro_rules! deterministic {
    ($($name:ident($($arg:ident),+) -> $t:ty;)+) => {
        $(
            #[doc = concat!("`", stringify!($name), "` from the `libm` crate (the C symbol).")]
            #[no_mangle]
            pub extern "C" fn $name($($arg: $t),+) -> $t {
                libm::$name($($arg),+)
            }
        )+
        /// The C names defined here.
        pub const DEFINED: &[&str] = &[$(stringify!($name),)+ "sincos", "sincosf"];

        /// Makes the linker take this module's definitions (references every one of them).
        pub fn ensure_linked() {
            $(std::hint::black_box($name as extern "C" fn($($arg: $t),+) -> $t);)+
            std::hint::black_box(sincos as unsafe extern "C" fn(f64, *mut f64, *mut f64));
            std::hint::black_box(sincosf as unsafe extern "C" fn(f32, *mut f32, *mut f32));
        }
    };
}

deterministic! {
    acos(x) -> f64; asin(x) -> f64; atan(x) -> f64; atan2(y, x) -> f64;
    cos(x) -> f64; sin(x) -> f64; tan(x) -> f64;
    cosh(x) -> f64; sinh(x) -> f64; tanh(x) -> f64;
    acosh(x) -> f64; asinh(x) -> f64; atanh(x) -> f64;
    exp(x) -> f64; exp2(x) -> f64; expm1(x) -> f64;
    log(x) -> f64; log2(x) -> f64; log10(x) -> f64; log1p(x) -> f64;
    pow(x, y) -> f64; cbrt(x) -> f64; hypot(x, y) -> f64;
    acosf(x) -> f32; asinf(x) -> f32; atanf(x) -> f32; atan2f(y, x) -> f32;
    cosf(x) -> f32; sinf(x) -> f32; tanf(x) -> f32;
    coshf(x) -> f32; sinhf(x) -> f32; tanhf(x) -> f32;
    expf(x) -> f32; exp2f(x) -> f32; expm1f(x) -> f32;
    logf(x) -> f32; log2f(x) -> f32; log10f(x) -> f32; log1pf(x) -> f32;
    powf(x, y) -> f32; cbrtf(x) -> f32; hypotf(x, y) -> f32;
}

/// `sincos` from the `libm` crate (the C symbol).
///
/// # Safety
/// `s` and `c` must be valid for writes, as C callers guarantee.
#[no_mangle]
pub unsafe extern "C" fn sincos(x: f64, s: *mut f64, c: *mut f64) {
    let (a, b) = libm::sincos(x);
    // SAFETY: the caller passes two valid output pointers (the C contract of sincos).
    unsafe {
        *s = a;
        *c = b;
    }
}

/// `sincosf` from the `libm` crate (the C symbol).
///
/// # Safety
/// `s` and `c` must be valid for writes, as C callers guarantee.
#[no_mangle]
pub unsafe extern "C" fn sincosf(x: f32, s: *mut f32, c: *mut f32) {
    let (a, b) = libm::sincosf(x);
    // SAFETY: as in `sincos`.
    unsafe {
        *s = a;
        *c = b;
    }
}

extern "C" {
    /// LAPACK's own version (reference LAPACK's `ILAVER`).
    fn ilaver_(major: *mut i32, minor: *mut i32, patch: *mut i32);
}

/// What a run computed with, recorded in `summary.json` under `numerics`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Numerics {
    /// The BLAS linked (package and version, from the build).
    pub blas: String,
    /// The LAPACK linked: package and version, and the version LAPACK reports.
    pub lapack: String,
    /// The math library behind `sin`, `exp`, `pow`, `atan2`...
    pub libm: String,
    /// True if none of those depends on the CPU (always, in this build).
    pub cpu_independent: bool,
}

/// This build's numerics.
pub fn describe() -> Numerics {
    ensure_linked();
    let (mut major, mut minor, mut patch) = (0, 0, 0);
    // SAFETY: ILAVER writes three integers through the pointers given; nothing else.
    unsafe { ilaver_(&mut major, &mut minor, &mut patch) };
    Numerics {
        blas: format!("reference BLAS, static ({})", env!("NUMERICS_BLAS_PACKAGE")),
        lapack: format!(
            "reference LAPACK {major}.{minor}.{patch}, static ({})",
            env!("NUMERICS_LAPACK_PACKAGE")
        ),
        libm: format!("pure Rust ({})", env!("NUMERICS_LIBM_CRATE")),
        cpu_independent: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small xorshift stream of doubles spread over many binades.
    fn inputs(n: usize) -> impl Iterator<Item = f64> {
        let mut s = 0x9E37_79B9_7F4A_7C15_u64;
        (0..n).map(move |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let mantissa = (s >> 12) as f64 / (1u64 << 52) as f64;
            let exponent = ((s & 0xff) as i32 - 128) / 8;
            (mantissa - 0.5) * 2f64.powi(exponent)
        })
    }

    #[test]
    fn std_math_is_the_deterministic_one() {
        // Through std (as every caller does): the libm crate's bits, every time. With glibc's
        // FMA variants about 0.07% of these would differ by an ulp on an FMA machine.
        for x in inputs(200_000) {
            let y = std::hint::black_box(x);
            assert_eq!(y.sin().to_bits(), libm::sin(y).to_bits(), "sin({y:e})");
            assert_eq!(y.cos().to_bits(), libm::cos(y).to_bits(), "cos({y:e})");
            assert_eq!(y.exp().to_bits(), libm::exp(y).to_bits(), "exp({y:e})");
            assert_eq!(
                y.atan2(0.7).to_bits(),
                libm::atan2(y, 0.7).to_bits(),
                "atan2({y:e})"
            );
            let a = y.abs();
            assert_eq!(a.ln().to_bits(), libm::log(a).to_bits(), "log({a:e})");
            assert_eq!(
                a.powf(1.37).to_bits(),
                libm::pow(a, 1.37).to_bits(),
                "pow({a:e})"
            );
        }
    }

    #[test]
    fn describe_names_the_reference_lapack() {
        let n = describe();
        assert!(n.lapack.starts_with("reference LAPACK 3."), "{}", n.lapack);
        assert!(n.cpu_independent);
    }
}
