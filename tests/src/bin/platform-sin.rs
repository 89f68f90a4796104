//! `platform-sin`: prints a hash of the platform's own `sin` and `cos` (the C library's, which
//! the stack no longer uses) over a sweep, for `tests/tests/host_independence.rs` to run with and
//! without `GLIBC_TUNABLES` and see whether the switch changes the C library's build here.

// The point is to call the C library's functions.
#![allow(clippy::disallowed_methods)]

fn main() {
    // FNV-1a over the bits of every value.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for i in 0..200_000 {
        let x = std::hint::black_box((i as f64 - 100_000.0) * 9.59e-4);
        for v in [x.sin(), x.cos()] {
            for b in v.to_bits().to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
    println!("{h:016x}");
}
