//! Seeding, in its own test binary: libtorch's generator is global, so tests that create
//! random weights on other threads of the same process would interleave their draws.

use cfpose_net::engine::manual_seed;
use tch::{Device, Kind, Tensor};

#[test]
fn seeding_makes_random_tensors_repeat() {
    manual_seed(7);
    let a = Tensor::randn([4], (Kind::Float, Device::Cpu));
    manual_seed(7);
    let b = Tensor::randn([4], (Kind::Float, Device::Cpu));
    manual_seed(8);
    let c = Tensor::randn([4], (Kind::Float, Device::Cpu));
    assert!(a.equal(&b));
    assert!(!a.equal(&c));
}
