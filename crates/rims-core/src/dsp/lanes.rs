//! Two `f64` lanes operated on lane by lane, and the CPU-feature checks of the run-time
//! dispatch: the crate's one user of `core::arch`.
//!
//! Each lane sees the very IEEE operations (no fused multiply-add) the scalar code would do,
//! so lane code gives the scalar code's bits. The operations are `#[inline(always)]`: a
//! lane operation that is not inlined costs a call per arithmetic instruction.

/// Two `f64` lanes, operated on lane by lane: SSE2 registers where the build has SSE2
/// (every x86_64 target: it is part of the baseline), a pair elsewhere. Each lane sees the
/// very IEEE operations (no fused multiply-add) the scalar code would do, so it gets the
/// same bits.
///
/// The intrinsics are `unsafe` only because they require SSE2, which the `cfg` guarantees.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
mod imp {
    use std::arch::x86_64::{
        __m128d, _mm_add_pd, _mm_and_si128, _mm_castpd_si128, _mm_castsi128_pd, _mm_cvtsd_f64,
        _mm_mul_pd, _mm_set1_epi64x, _mm_set1_pd, _mm_set_pd, _mm_setzero_si128, _mm_slli_epi64,
        _mm_sub_epi64, _mm_sub_pd, _mm_unpackhi_pd, _mm_xor_si128,
    };

    #[derive(Clone, Copy)]
    pub(crate) struct F2(__m128d);

    impl F2 {
        #[inline(always)]
        pub(crate) fn new(lo: f64, hi: f64) -> Self {
            // SAFETY: SSE2 is enabled (cfg)
            F2(unsafe { _mm_set_pd(hi, lo) })
        }
        #[inline(always)]
        pub(crate) fn splat(x: f64) -> Self {
            // SAFETY: SSE2 is enabled (cfg)
            F2(unsafe { _mm_set1_pd(x) })
        }
        #[inline(always)]
        pub(crate) fn lo(self) -> f64 {
            // SAFETY: SSE2 is enabled (cfg)
            unsafe { _mm_cvtsd_f64(self.0) }
        }
        #[inline(always)]
        pub(crate) fn hi(self) -> f64 {
            // SAFETY: SSE2 is enabled (cfg)
            unsafe { _mm_cvtsd_f64(_mm_unpackhi_pd(self.0, self.0)) }
        }
        /// The quadrant selection of `sin_cos`, lane by lane: with `q` the two lowest bits
        /// of `k_round`'s bit pattern, `(s, c)`, `(c, −s)`, `(−s, −c)`, `(−c, s)` for
        /// `q = 0, 1, 2, 3` (a swap where bit 0 is set, then sign-bit flips).
        #[inline(always)]
        pub(crate) fn quadrant(s: F2, c: F2, k_round: F2) -> (F2, F2) {
            // SAFETY: SSE2 is enabled (cfg); these are bit operations on register values
            unsafe {
                let k = _mm_castpd_si128(k_round.0);
                let (si, ci) = (_mm_castpd_si128(s.0), _mm_castpd_si128(c.0));
                // all ones where bit 0 is set: swap
                let swap = _mm_sub_epi64(_mm_setzero_si128(), _mm_and_si128(k, _mm_set1_epi64x(1)));
                let d = _mm_and_si128(_mm_xor_si128(si, ci), swap);
                let (a, b) = (_mm_xor_si128(si, d), _mm_xor_si128(ci, d));
                // a is negated where bit 1 is set, b where bit 0 xor bit 1 is
                let bit0 = _mm_slli_epi64::<63>(k);
                let neg_a = _mm_and_si128(_mm_slli_epi64::<62>(k), _mm_set1_epi64x(i64::MIN));
                let neg_b = _mm_xor_si128(bit0, neg_a);
                (
                    F2(_mm_castsi128_pd(_mm_xor_si128(a, neg_a))),
                    F2(_mm_castsi128_pd(_mm_xor_si128(b, neg_b))),
                )
            }
        }
    }

    impl std::ops::Add for F2 {
        type Output = F2;
        #[inline(always)]
        fn add(self, o: F2) -> F2 {
            // SAFETY: SSE2 is enabled (cfg)
            F2(unsafe { _mm_add_pd(self.0, o.0) })
        }
    }
    impl std::ops::Sub for F2 {
        type Output = F2;
        #[inline(always)]
        fn sub(self, o: F2) -> F2 {
            // SAFETY: SSE2 is enabled (cfg)
            F2(unsafe { _mm_sub_pd(self.0, o.0) })
        }
    }
    impl std::ops::Mul for F2 {
        type Output = F2;
        #[inline(always)]
        fn mul(self, o: F2) -> F2 {
            // SAFETY: SSE2 is enabled (cfg)
            F2(unsafe { _mm_mul_pd(self.0, o.0) })
        }
    }
}

/// Two `f64` lanes (see the SSE2 version).
#[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
mod imp {
    #[derive(Clone, Copy)]
    pub(crate) struct F2([f64; 2]);

    impl F2 {
        #[inline(always)]
        pub(crate) fn new(lo: f64, hi: f64) -> Self {
            F2([lo, hi])
        }
        #[inline(always)]
        pub(crate) fn splat(x: f64) -> Self {
            F2([x, x])
        }
        #[inline(always)]
        pub(crate) fn lo(self) -> f64 {
            self.0[0]
        }
        #[inline(always)]
        pub(crate) fn hi(self) -> f64 {
            self.0[1]
        }
        /// The quadrant selection of `sin_cos` (see the SSE2 version).
        #[inline(always)]
        pub(crate) fn quadrant(s: F2, c: F2, k_round: F2) -> (F2, F2) {
            const SIGN: u64 = 1 << 63;
            let (mut so, mut co) = ([0.0; 2], [0.0; 2]);
            for l in 0..2 {
                let q = k_round.0[l].to_bits() & 3;
                let (a, b) = if q & 1 == 0 {
                    (s.0[l], c.0[l])
                } else {
                    (c.0[l], s.0[l])
                };
                let neg_a = if q & 2 != 0 { SIGN } else { 0 };
                let neg_b = if q == 1 || q == 2 { SIGN } else { 0 };
                so[l] = f64::from_bits(a.to_bits() ^ neg_a);
                co[l] = f64::from_bits(b.to_bits() ^ neg_b);
            }
            (F2(so), F2(co))
        }
    }

    impl std::ops::Add for F2 {
        type Output = F2;
        #[inline(always)]
        fn add(self, o: F2) -> F2 {
            F2([self.0[0] + o.0[0], self.0[1] + o.0[1]])
        }
    }
    impl std::ops::Sub for F2 {
        type Output = F2;
        #[inline(always)]
        fn sub(self, o: F2) -> F2 {
            F2([self.0[0] - o.0[0], self.0[1] - o.0[1]])
        }
    }
    impl std::ops::Mul for F2 {
        type Output = F2;
        #[inline(always)]
        fn mul(self, o: F2) -> F2 {
            F2([self.0[0] * o.0[0], self.0[1] * o.0[1]])
        }
    }
}

pub(crate) use imp::F2;

/// How the filter kernels round a multiply followed by an add (`a·b + c`): the one place
/// their arithmetic depends on the CPU.
///
/// [`Fused`] is [`f64::mul_add`] (one rounding): an instruction where the code is compiled
/// for hardware FMA (the AVX2 and AVX-512 copies, aarch64, an x86-64 build with
/// `target-feature=+fma`), but a call to the C library's `fma` elsewhere, which on a CPU
/// without FMA is a software emulation many times slower. [`Unfused`] is `a * b + c` (two
/// roundings, two instructions on any CPU). [`Portable`] is what the portable copy uses.
pub(crate) trait MulAdd {
    /// `a·b + c`, rounded as the implementor says.
    fn mul_add(a: f64, b: f64, c: f64) -> f64;
}

/// `a·b + c` with one rounding ([`f64::mul_add`]).
pub(crate) enum Fused {}

/// `a·b + c` with two roundings (a multiply, then an add).
#[cfg_attr(
    any(target_arch = "aarch64", target_feature = "fma"),
    allow(dead_code) // (the tests' comparison only)
)]
pub(crate) enum Unfused {}

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

impl MulAdd for Unfused {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// Whether the build's target itself has hardware FMA, so that the portable copy can fuse
/// without calling the C library (aarch64 always has it).
pub(crate) const PORTABLE_FUSED: bool = cfg!(any(target_arch = "aarch64", target_feature = "fma"));

/// The rounding of the portable copy of the kernels: [`Fused`] where the build's target has
/// hardware FMA ([`PORTABLE_FUSED`]), [`Unfused`] elsewhere (x86-64 baseline builds).
#[cfg(any(target_arch = "aarch64", target_feature = "fma"))]
pub(crate) type Portable = Fused;
/// The rounding of the portable copy of the kernels (see the other definition).
#[cfg(not(any(target_arch = "aarch64", target_feature = "fma")))]
pub(crate) type Portable = Unfused;

/// Which kernels the run-time dispatch may choose: the environment variable
/// [`SimdMode::ENV`] (`RIMS_SIMD`), read once per process, the first time a filter or a
/// live pipeline is built.
///
/// * unset, empty or `detect` — [`SimdMode::Detect`]: the widest copies the CPU has
///   (AVX-512F + FMA, AVX2 + FMA on x86-64);
/// * `portable` — [`SimdMode::Portable`]: never the wide copies, as on a CPU without AVX2
///   and FMA (`RIMS_SIMD=portable rims-cli analyze …` measures and checks that path on any
///   machine).
///
/// The programs check the variable at start ([`SimdMode::from_env`]) and refuse any other
/// value; the library, which cannot report, takes an unknown value as `detect`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimdMode {
    /// The widest kernels the CPU has.
    Detect,
    /// The portable kernels only.
    Portable,
}

/// An unknown value of [`SimdMode::ENV`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "environment variable {}={value:?}: expected `detect` or `portable`",
    SimdMode::ENV
)]
pub struct SimdModeError {
    /// The value found.
    pub value: String,
}

impl SimdMode {
    /// The environment variable read by [`SimdMode::current`].
    pub const ENV: &'static str = "RIMS_SIMD";

    /// Parse a value of [`SimdMode::ENV`] (`None`: not set).
    pub fn parse(value: Option<&str>) -> Result<SimdMode, SimdModeError> {
        match value {
            None | Some("") | Some("detect") => Ok(SimdMode::Detect),
            Some("portable") => Ok(SimdMode::Portable),
            Some(v) => Err(SimdModeError {
                value: v.to_string(),
            }),
        }
    }

    /// The mode the environment asks for now (read afresh; for the programs' check at start).
    pub fn from_env() -> Result<SimdMode, SimdModeError> {
        match std::env::var(Self::ENV) {
            Ok(v) => Self::parse(Some(&v)),
            Err(std::env::VarError::NotPresent) => Ok(SimdMode::Detect),
            Err(std::env::VarError::NotUnicode(v)) => Err(SimdModeError {
                value: v.to_string_lossy().into_owned(),
            }),
        }
    }

    /// The mode of this process: [`SimdMode::from_env`] the first time it is called (an
    /// unknown value counts as [`SimdMode::Detect`]), the same answer ever after, so every
    /// filter and pipeline of a process runs the same kernels.
    pub fn current() -> SimdMode {
        static MODE: std::sync::OnceLock<SimdMode> = std::sync::OnceLock::new();
        *MODE.get_or_init(|| Self::from_env().unwrap_or(SimdMode::Detect))
    }

    /// The kernels this process runs, for logs and benchmarks: `avx512f+fma`, `avx2+fma`,
    /// `portable, fused` (hardware FMA in the build's target) or `portable, unfused`.
    pub fn kernels() -> &'static str {
        #[cfg(target_arch = "x86_64")]
        {
            if has_avx512f_fma() {
                return "avx512f+fma";
            }
            if has_avx2_fma() {
                return "avx2+fma";
            }
        }
        if PORTABLE_FUSED {
            "portable, fused"
        } else {
            "portable, unfused"
        }
    }
}

/// Whether the wide copies (filter kernels, live drain) run: the CPU has AVX2 and FMA and
/// [`SimdMode::current`] allows them.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx2_fma() -> bool {
    SimdMode::current() == SimdMode::Detect
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
}

/// Whether the filter kernels' widest copies run: the CPU has AVX-512F and FMA and
/// [`SimdMode::current`] allows them.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx512f_fma() -> bool {
    SimdMode::current() == SimdMode::Detect
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("fma")
}
