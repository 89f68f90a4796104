//! The structured QP of one SQP iteration (N = 30, unicycle-like, saturating inputs): our
//! Riccati solver by its active-set phase and by its interior point alone, against clarabel on
//! the same QP as one sparse problem (matrix assembly and setup included: what using it per
//! SQP iteration would cost).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

// Shared with the clarabel test, which reads the parts the benchmark does not.
#[allow(dead_code)]
#[path = "../tests/common/qp_problems.rs"]
mod qp_problems;

use qp_problems::{solve_with_clarabel, unicycle_qp};

fn qp(c: &mut Criterion) {
    let problems: Vec<_> = (0..10).map(|seed| unicycle_qp(30, seed, false)).collect();
    let mut i = 0;
    c.bench_function("qp N = 30 riccati active set", |b| {
        let mut qps = problems.clone();
        b.iter(|| {
            i = (i + 1) % qps.len();
            black_box(qps[i].solve())
        })
    });
    c.bench_function("qp N = 30 riccati interior point", |b| {
        let mut qps = problems.clone();
        for q in &mut qps {
            q.method = nrb_controller::qp::QpMethod::InteriorPoint;
        }
        b.iter(|| {
            i = (i + 1) % qps.len();
            black_box(qps[i].solve())
        })
    });
    c.bench_function("qp N = 30 clarabel", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(solve_with_clarabel(&problems[i]).objective)
        })
    });
}

criterion_group!(benches, qp);
criterion_main!(benches);
