//! One optimiser step (forward, losses, backward, Adam) of each architecture at the `make train`
//! stage-2 batch (16 frames of 64x64; temporal: 4 windows of 4), one libtorch thread.
mod common;
use criterion::{Criterion, criterion_group, criterion_main};
use spade_train::fit::losses;
use spade_train::model::{Arch, Remover};
use tch::{Device, nn, nn::OptimizerConfig};

fn bench(c: &mut Criterion) {
    tch::set_num_threads(1);
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10);
    for arch in [Arch::Frame, Arch::Temporal, Arch::TemporalNolstm] {
        let cfg = common::config(arch);
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = Remover::new(&vs.root(), &cfg.model);
        let mut opt = nn::Adam::default().build(&vs, cfg.lr).unwrap();
        let (sp, df, _) = common::batch(&cfg);
        g.bench_function(arch.name(), |b| {
            b.iter(|| {
                let l = losses(&model, &cfg, &sp, &df);
                opt.backward_step(&l.total);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
