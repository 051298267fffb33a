//! The instruction set the pixel loops run on: the x86-64 baseline every
//! build targets, or AVX2 (with BMI and LZCNT) where the CPU has it, picked
//! at run time so that one binary runs anywhere.
//!
//! The two compile the same Rust and give the same bytes: no float
//! operation changes (Rust never contracts a multiply and an add into an
//! FMA, and FMA is not enabled), only the encoding, the registers and the
//! integer instructions do (BENCHMARKS.md has the gain). With AVX2 a few
//! loops also run hand-written lanes (the speckle's and fibres' lattice
//! hash, `lattice_rows.rs`; the vessel maps' skip test,
//! `SegmentBox::may_draw_avx2`), with the same operations in the same
//! order. A test renders frames both ways and compares them.

/// Which of the two compilations a pixel loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Isa {
    /// Only true where the CPU was found to have AVX2, BMI1, BMI2 and LZCNT.
    avx2: bool,
}

impl Isa {
    /// The best this CPU runs.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            Isa { avx2: has!("avx2") && has!("bmi1") && has!("bmi2") && has!("lzcnt") }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Isa { avx2: false }
    }

    /// The baseline, on any CPU.
    pub fn portable() -> Isa {
        Isa { avx2: false }
    }

    /// Whether the AVX2 compilation may run.
    pub fn avx2(self) -> bool {
        self.avx2
    }
}

impl Default for Isa {
    fn default() -> Isa {
        Isa::detect()
    }
}

/// A method `$name(&self, isa: Isa, args..)` that runs `$body` (an
/// `#[inline(always)]` method of the same arguments) compiled for the
/// baseline or, where `isa` allows, inlined into a twin `$avx2` compiled
/// with the features [`Isa::detect`] checks; the one place those features
/// are named for codegen.
macro_rules! compiled_for_isa {
    ($(#[$doc:meta])* fn $name:ident / $avx2:ident => $body:ident (&self $(, $arg:ident: $ty:ty)* $(,)?)) => {
        $(#[$doc])*
        fn $name(&self, isa: $crate::sim::isa::Isa $(, $arg: $ty)*) {
            #[cfg(target_arch = "x86_64")]
            if isa.avx2() {
                // SAFETY: `Isa::avx2` is true only where the CPU has the features.
                return unsafe { self.$avx2($($arg),*) };
            }
            let _ = isa;
            self.$body($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,bmi1,bmi2,lzcnt")]
        fn $avx2(&self $(, $arg: $ty)*) {
            self.$body($($arg),*)
        }
    };
}
pub(crate) use compiled_for_isa;
