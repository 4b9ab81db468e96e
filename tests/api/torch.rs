//! libtorch is set up: a small GRU forward/backward through tch (threads set explicitly).

use tch::nn::{self, Module, OptimizerConfig, RNN};
use tch::{Device, Kind, Tensor};

#[test]
fn gru_forward_backward_reduces_the_loss() {
    tch::set_num_threads(1);
    tch::set_num_interop_threads(1);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let gru = nn::gru(&root / "gru", 3, 8, Default::default());
    let head = nn::linear(&root / "head", 8, 1, Default::default());
    let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
    // batch_first: [batch 4, time 5, features 3]; target: sum of the inputs at the last step.
    let x = Tensor::randn([4, 5, 3], (Kind::Float, Device::Cpu));
    let y = x.select(1, 4).sum_dim_intlist(-1, true, Kind::Float);
    let loss_of = |gru: &nn::GRU| {
        let (out, _) = gru.seq(&x);
        assert_eq!(out.size(), vec![4, 5, 8]);
        head.forward(&out.select(1, 4))
            .mse_loss(&y, tch::Reduction::Mean)
    };
    let first = loss_of(&gru);
    let first_value = first.double_value(&[]);
    assert!(first_value.is_finite());
    for _ in 0..30 {
        let loss = loss_of(&gru);
        opt.backward_step(&loss);
    }
    let last_value = loss_of(&gru).double_value(&[]);
    assert!(
        last_value < first_value,
        "training lowers the loss: {first_value} -> {last_value}"
    );
    // Gradients reached the GRU weights.
    let grads: f64 = vs
        .trainable_variables()
        .iter()
        .map(|v| v.grad().abs().sum(Kind::Float).double_value(&[]))
        .sum();
    assert!(grads > 0.0);
}
