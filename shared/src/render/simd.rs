//! The SIMD instruction sets the CPU renderer's hot loops are compiled for besides x86-64's baseline (SSE2), and
//! which of them this CPU runs. Each level's code does the same IEEE operations in the same order (Rust never fuses
//! a multiply and an add on its own), so every level gives the same images bit for bit; only the speed differs.

/// Environment variable that caps the level the CPU renderer uses: `baseline`, `avx2` or `avx512` (for benchmarks
/// and tests of the lower levels' code on a CPU that has the higher ones). Unset, or any other value: no cap.
pub const CPU_SIMD_ENV: &str = "SPECTRAVOL_CPU_SIMD";

/// A set of x86-64 instruction-set extensions, from the least to the most.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// x86-64's baseline: SSE2, four f32 per register.
    Baseline,
    /// AVX2 and FMA: eight f32 per register, 16 registers.
    Avx2,
    /// AVX2 with AVX-512 F, VL, BW and DQ: sixteen f32 per register, 32 registers.
    Avx512,
}

impl Level {
    /// The most this CPU has, capped by [`CPU_SIMD_ENV`] (both asked once per process).
    pub fn detected() -> Level {
        static LEVEL: std::sync::OnceLock<Level> = std::sync::OnceLock::new();
        *LEVEL.get_or_init(|| {
            let cap = std::env::var(CPU_SIMD_ENV).ok().and_then(|v| Level::parse(&v));
            Level::of_cpu().min(cap.unwrap_or(Level::Avx512))
        })
    }

    /// The level a [`CPU_SIMD_ENV`] value names.
    fn parse(name: &str) -> Option<Level> {
        match name {
            "baseline" => Some(Level::Baseline),
            "avx2" => Some(Level::Avx2),
            "avx512" => Some(Level::Avx512),
            _ => None,
        }
    }

    /// The most this CPU has.
    fn of_cpu() -> Level {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") {
                let wide = has!("avx512f") && has!("avx512vl") && has!("avx512bw") && has!("avx512dq");
                return if wide { Level::Avx512 } else { Level::Avx2 };
            }
        }
        Level::Baseline
    }
}

/// For the tests of a SIMD march: true where this CPU runs `level` ([`Level::detected`]); else says that `what` is
/// never used here, and the test has nothing to check.
#[cfg(test)]
pub(crate) fn cpu_runs(level: Level, what: &str) -> bool {
    let runs = Level::detected() >= level;
    if !runs {
        eprintln!("this CPU does not run {level:?}: {what} never used here");
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_environment_names_each_level_and_nothing_else() {
        assert_eq!(Level::parse("baseline"), Some(Level::Baseline));
        assert_eq!(Level::parse("avx2"), Some(Level::Avx2));
        assert_eq!(Level::parse("avx512"), Some(Level::Avx512));
        assert_eq!(Level::parse("AVX2"), None);
        assert_eq!(Level::parse(""), None);
    }

    #[test]
    fn the_detected_level_is_one_the_cpu_has() {
        assert!(Level::detected() <= Level::of_cpu());
    }
}
