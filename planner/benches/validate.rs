//! Validation of the default plan (10 stitches: geometry, key poses, and the rehearsal of all
//! 70 primitives with the cell's clearance along every joint path), against its parts.
#![allow(clippy::unwrap_used)]
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use suture_planner::{
    MotionSettings, Plan, ReachSettings, check_geometry, check_reachability, rehearse, validate,
    validate_with,
};

fn bench(c: &mut Criterion) {
    let plan = Plan::default_plan();
    let mut g = c.benchmark_group("validate/default-plan");
    g.sample_size(10);
    g.bench_function("full", |b| {
        b.iter(|| validate(black_box(&plan), ReachSettings::default()).unwrap())
    });
    g.bench_function("without-clearance", |b| {
        b.iter(|| {
            validate_with(
                black_box(&plan),
                ReachSettings::default(),
                MotionSettings::default(),
                None,
            )
            .unwrap()
        })
    });
    g.bench_function("geometry", |b| b.iter(|| check_geometry(black_box(&plan))));
    g.bench_function("key-poses", |b| {
        b.iter(|| check_reachability(black_box(&plan), ReachSettings::default()).unwrap())
    });
    g.bench_function("rehearsal-only", |b| {
        b.iter(|| rehearse(black_box(&plan), MotionSettings::default(), None).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
