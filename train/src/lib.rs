//! spade-train: trains the frame and temporal models with tch (libtorch) and exports them to ONNX.
//!
//! This crate is the only one in the workspace that links libtorch; `spade-infer` never does.

/// Threads libtorch uses for intra-op work. On 2 shared cores one thread was faster than two and
/// bit-reproducible (see STACK.md).
pub fn set_threads(n: i32) {
    tch::set_num_threads(n);
}

#[cfg(test)]
mod tests {
    use tch::{Kind, Tensor};

    #[test]
    fn libtorch_is_linked_and_computes() {
        // A real computation through libtorch: a 2x2 matrix product and a conv output size.
        let a = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).reshape([2, 2]);
        let b = a.matmul(&a);
        let v: Vec<f32> = b.flatten(0, -1).try_into().unwrap();
        assert_eq!(v, vec![7.0, 10.0, 15.0, 22.0]);
        let x = Tensor::ones([1, 3, 8, 8], (Kind::Float, tch::Device::Cpu));
        let w = Tensor::ones([4, 3, 3, 3], (Kind::Float, tch::Device::Cpu));
        let y = x.conv2d(&w, None::<Tensor>, [2, 2], [1, 1], [1, 1], 1);
        assert_eq!(y.size(), vec![1, 4, 4, 4]);
        // Interior outputs see all 27 ones.
        assert_eq!(y.double_value(&[0, 0, 2, 2]), 27.0);
    }
}
