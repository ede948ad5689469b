//! Runtime choice of the instruction set for the vectorised kernels.
//!
//! The wheel is built for the x86-64 baseline (SSE2), where the compiler vectorises the row
//! kernels 2 `f64` / 16 `u8` wide. [`avx2_dispatch!`] compiles a function a second time for
//! AVX2 (twice as wide) and picks that copy at run time when the CPU has AVX2. Both copies
//! compute the same values bit for bit: the code only uses exact integer arithmetic and
//! IEEE `+ − × /` and comparisons, which give the same results at any vector width (the
//! compiler never fuses `a·b + c` into an FMA without an explicit `mul_add`, and FMA is not
//! enabled here).

/// Defines `fn $name(args) -> ret { body }` whose body is compiled for the baseline and for
/// AVX2, the AVX2 copy used when the CPU supports it. Functions that the body calls must be
/// `#[inline(always)]` to be compiled into the AVX2 copy.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        avx2_dispatch! { $(#[$m])* $vis fn $name($($arg: $ty),*) -> () $body }
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn imp($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) -> $ret {
                    imp($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: `avx2` only requires the AVX2 instructions, which this CPU has
                    // (checked on the line above); the body itself is safe code.
                    return unsafe { avx2($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

pub(super) use avx2_dispatch;
