//! Run-time choice of the SIMD instruction set, shared by the two places that compile code for
//! it: the f64 [`Real::vectorize`](crate::scalar::Real::vectorize) hook and the Gram kernel of
//! [`crate::gram`]. One dispatch for both means they take the same path on a given CPU.
//!
//! The widest set the CPU has is used unless the environment variable [`SIMD_ENV`] caps it
//! (`avx512`, `avx2` or `baseline`), read once per process: that runs the narrower paths of an
//! AVX2-only CPU, or the baseline of any other target, on a machine that has more, so that tests
//! can compare them. A cap never raises the level above what the CPU has.

use std::sync::OnceLock;

/// The environment variable that caps the instruction set: one of [`SIMD_SETTINGS`].
pub const SIMD_ENV: &str = "GVS_SIMD";

/// The values [`SIMD_ENV`] takes (any case), from wide to narrow.
pub const SIMD_SETTINGS: [&str; 3] = ["avx512", "avx2", "baseline"];

/// The widest SIMD instruction set this CPU has, as a `pulp` token whose `vectorize(f)` runs `f`
/// compiled for it (`pulp` checks the CPU and enters the target-feature region; nothing here is
/// `unsafe`). Only code that `f` inlines is compiled for it.
#[derive(Debug, Clone, Copy)]
pub(crate) enum SimdLevel {
    /// AVX-512 (F, DQ, BW, VL, CD) with AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx512(pulp::x86::V4),
    /// AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2(pulp::x86::V3),
    /// The target's baseline (SSE2 on x86-64).
    Baseline,
}

/// The highest level [`SIMD_ENV`] allows, ordered from narrow to wide.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Cap {
    Baseline,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx2,
    Avx512,
}

/// Parses a value of [`SIMD_ENV`]; `None` for anything but [`SIMD_SETTINGS`].
fn parse_cap(value: &str) -> Option<Cap> {
    let caps = [Cap::Avx512, Cap::Avx2, Cap::Baseline];
    let value = value.trim().to_ascii_lowercase();
    SIMD_SETTINGS.iter().position(|s| *s == value).map(|i| caps[i])
}

/// The cap of this process (no cap when [`SIMD_ENV`] is unset, empty or not one of the names;
/// the Python facade rejects such a value with a clear error before anything runs).
fn cap() -> Cap {
    static CAP: OnceLock<Cap> = OnceLock::new();
    *CAP.get_or_init(|| std::env::var(SIMD_ENV).ok().as_deref().and_then(parse_cap).unwrap_or(Cap::Avx512))
}

/// See [`SimdLevel`]; cheap (the CPU check and the cap are cached).
#[inline(always)]
pub(crate) fn simd_level() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        let cap = cap();
        if cap >= Cap::Avx512 {
            if let Some(simd) = pulp::x86::V4::try_new() {
                return SimdLevel::Avx512(simd);
            }
        }
        if cap >= Cap::Avx2 {
            if let Some(simd) = pulp::x86::V3::try_new() {
                return SimdLevel::Avx2(simd);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = cap();
    SimdLevel::Baseline
}

/// The name of the instruction set the kernels dispatch to in this process: `"avx512"`,
/// `"avx2"` or `"baseline"` (what `python -m didp.bench sim` reports).
pub fn simd_level_name() -> &'static str {
    match simd_level() {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512(_) => "avx512",
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2(_) => "avx2",
        SimdLevel::Baseline => "baseline",
    }
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_parse_and_order_from_narrow_to_wide() {
        assert_eq!(parse_cap("AVX2"), Some(Cap::Avx2));
        assert_eq!(parse_cap(" avx512 "), Some(Cap::Avx512));
        assert_eq!(parse_cap("baseline"), Some(Cap::Baseline));
        assert_eq!(parse_cap("sse4"), None);
        assert!(Cap::Baseline < Cap::Avx2 && Cap::Avx2 < Cap::Avx512);
        assert!(SIMD_SETTINGS.iter().all(|s| parse_cap(s).is_some()) && parse_cap("").is_none());
    }

    #[test]
    fn the_reported_level_is_the_dispatched_one() {
        let name = simd_level_name();
        assert!(["avx512", "avx2", "baseline"].contains(&name), "{name}");
        if let Some(cap) = std::env::var(SIMD_ENV).ok().as_deref().and_then(parse_cap) {
            assert!(parse_cap(name).unwrap() <= cap, "{name} above the cap {cap:?}");
        }
    }
}
