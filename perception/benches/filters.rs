//! Criterion benchmarks of the filters' hot paths: one UKF predict+update for the unicycle (n = 5)
//! and bicycle (n = 6) scenarios, the EKF for comparison, and a 30-step covariance propagation.

use nrb_core::math;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::SVector;
use nrb_core::Scenario;
use nrb_perception::{Ekf, Propagator, Ukf};

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

fn ukf_step<const N: usize, const P: usize>(c: &mut Criterion, name: &str, u: [f64; 2]) {
    let s = scenario(name);
    let mut f = Ukf::<N, P>::from_scenario(&s).unwrap();
    let start = *f.estimate();
    let mut y = SVector::<f64, P>::zeros();
    s.sensor
        .measure(start.mean.as_slice(), s.model.robot_dim(), y.as_mut_slice());
    c.bench_function(&format!("ukf predict+update {name} (n = {N})"), |b| {
        b.iter(|| {
            f.set_estimate(start);
            f.predict(black_box(&u), Some(&y)).unwrap();
            f.update(black_box(&y)).unwrap();
            black_box(f.estimate().covariance[(0, 0)])
        })
    });
    let mut e = Ekf::<N, P>::from_scenario(&s).unwrap();
    c.bench_function(&format!("ekf predict+update {name} (n = {N})"), |b| {
        b.iter(|| {
            e.set_estimate(start);
            e.predict(black_box(&u), Some(&y)).unwrap();
            e.update(black_box(&y)).unwrap();
            black_box(e.estimate().covariance[(0, 0)])
        })
    });
}

fn propagation(c: &mut Criterion) {
    let s = scenario("unicycle");
    let f = Ukf::<5, 5>::from_scenario(&s).unwrap();
    let start = *f.estimate();
    let mut p = Propagator::new(f, &s.model, s.sensor);
    let inputs: Vec<f64> = (0..30)
        .flat_map(|k| [0.4, 0.3 * math::sin(k as f64 * 0.2)])
        .collect();
    let mut out = Vec::with_capacity(30);
    c.bench_function("ukf covariance propagation, 30 steps (unicycle)", |b| {
        b.iter(|| {
            p.run(black_box(&start), black_box(&inputs), 2, &mut out)
                .unwrap();
            black_box(out.len())
        })
    });
}

fn benches(c: &mut Criterion) {
    ukf_step::<5, 5>(c, "unicycle", [0.4, 0.2]);
    ukf_step::<6, 4>(c, "bicycle", [0.5, 0.1]);
    propagation(c);
}

criterion_group!(filters, benches);
criterion_main!(filters);
