//! Per-thread scratch buffers for the hot paths, so the public `_into` functions allocate
//! nothing after their first call on a thread. The hot loops work on 16-byte `Vec3A` copies
//! of their inputs: one SIMD load and multiply-add per sparse entry instead of three scalar
//! ones.

use glam::{Vec3, Vec3A};
use std::cell::RefCell;

thread_local! {
    static A: RefCell<Vec<Vec3A>> = const { RefCell::new(Vec::new()) };
    static B: RefCell<Vec<Vec3A>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` with `src` widened to `Vec3A` and a zeroed `Vec3A` buffer of `n_out` entries
/// (both thread-local; a nested call falls back to fresh buffers).
pub(crate) fn with_widened<R>(
    src: &[Vec3],
    n_out: usize,
    f: impl FnOnce(&[Vec3A], &mut [Vec3A]) -> R,
) -> R {
    A.with(|a| {
        B.with(|b| match (a.try_borrow_mut(), b.try_borrow_mut()) {
            (Ok(mut a), Ok(mut b)) => {
                a.clear();
                a.extend(src.iter().map(|&v| Vec3A::from(v)));
                b.clear();
                b.resize(n_out, Vec3A::ZERO);
                f(&a, &mut b)
            }
            _ => {
                let a: Vec<Vec3A> = src.iter().map(|&v| Vec3A::from(v)).collect();
                let mut b = vec![Vec3A::ZERO; n_out];
                f(&a, &mut b)
            }
        })
    })
}
