//! Flush-to-zero while a graph runs on this thread.
//!
//! The models mask attention with a score of -1e9, so every masked entry of a softmax takes
//! the exponential of a number far below float32's normal range. The result is 0 either way,
//! but without flush-to-zero the CPU reaches it through a denormal intermediate, each costing a
//! microcode assist: onnxruntime's softmax over scores with 30% of them masked ran 11x slower
//! than over none (docs/BENCHMARKS.md, "Faster single decisions"), which matters wherever
//! robots cannot serve every task. The sessions run one intra-op thread, the caller's, so
//! setting the caller's flag for the run is enough (onnxruntime's own
//! `session.set_denormal_as_zero` sets it on pool threads only). It is restored afterwards,
//! so the rest of the program keeps IEEE denormals. Only FTZ (results) is set, not DAZ
//! (inputs): a denormal input still reads as itself.

/// Flush-to-zero on for this thread until dropped.
pub(super) struct FlushToZero {
    saved: u64,
}

impl FlushToZero {
    pub fn on() -> Self {
        let saved = arch::read();
        arch::write(saved | arch::FTZ);
        Self { saved }
    }
}

impl Drop for FlushToZero {
    fn drop(&mut self) {
        arch::write(self.saved);
    }
}

#[cfg(target_arch = "x86_64")]
mod arch {
    /// MXCSR's flush-to-zero bit.
    pub const FTZ: u64 = 1 << 15;
    /// MXCSR's sticky exception flags, which arithmetic sets.
    #[cfg(test)]
    pub const FLAGS: u64 = 0x3f;

    pub fn read() -> u64 {
        let mut csr: u32 = 0;
        // SAFETY: stores the SSE control register into a local u32.
        unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags)) };
        u64::from(csr)
    }

    pub fn write(value: u64) {
        let csr = value as u32;
        // SAFETY: loads a value read from MXCSR, with at most the FTZ bit added: it changes
        // only how this thread rounds results below the normal range.
        unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly, preserves_flags)) };
    }
}

#[cfg(target_arch = "aarch64")]
mod arch {
    /// FPCR's flush-to-zero bit.
    pub const FTZ: u64 = 1 << 24;
    /// FPCR holds no exception flags (FPSR does).
    #[cfg(test)]
    pub const FLAGS: u64 = 0;

    pub fn read() -> u64 {
        let fpcr: u64;
        // SAFETY: reads the floating-point control register.
        unsafe { std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack, preserves_flags)) };
        fpcr
    }

    pub fn write(value: u64) {
        // SAFETY: writes back a value read from FPCR, with at most the FZ bit added.
        unsafe { std::arch::asm!("msr fpcr, {}", in(reg) value, options(nomem, nostack, preserves_flags)) };
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
mod arch {
    pub const FTZ: u64 = 0;
    pub fn read() -> u64 {
        0
    }
    pub fn write(_: u64) {}
}

#[cfg(all(test, any(target_arch = "x86_64", target_arch = "aarch64")))]
mod tests {
    use super::*;

    /// Half the smallest normal f32: a denormal without FTZ, 0 with it.
    fn half_min() -> f32 {
        std::hint::black_box(f32::MIN_POSITIVE) * std::hint::black_box(0.5)
    }

    /// The control bits, without the exception flags the arithmetic sets.
    fn controls() -> u64 {
        arch::read() & !arch::FLAGS
    }

    #[test]
    fn flushes_only_while_held_and_restores_the_register() {
        let before = controls();
        assert!(half_min() > 0.0, "denormals are kept outside");
        {
            let _ftz = FlushToZero::on();
            assert_eq!(half_min(), 0.0, "flushed while held");
            assert_eq!(controls(), before | arch::FTZ);
            assert_eq!(std::hint::black_box(1.5f32) * 2.0, 3.0, "normal arithmetic unchanged");
        }
        assert_eq!(controls(), before, "the register is restored");
        assert!(half_min() > 0.0);
    }
}
