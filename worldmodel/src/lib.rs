//! Learned ultrasound world model and goal-conditioned policy (paper section II-B/II-C), in tch.
//!
//! It implements `controllers`' `Imager` and `Policy` ports and imports `controllers` only: never
//! the twin, the phantom, the drivers or the campaign engine (datasets come in as files).

pub mod cdit;
pub mod checkpoint;
pub mod config;
pub mod diffusion;
pub mod embed;
pub mod eval_wm;
pub mod imager;
pub mod lpips;
pub mod metrics;
pub mod pipeline;
pub mod ranking;
pub mod seeded;
pub mod torchscript;
pub mod train;
pub mod vae;
pub mod world_model;

pub mod data;
pub mod policy;
pub mod visual;

/// The device to run on: CUDA when libtorch sees a GPU (built with the `cuda` feature), else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_loads_and_computes() {
        let a = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let s = (&a * &a).sum(tch::Kind::Float);
        assert_eq!(s.double_value(&[]), 14.0);
    }
}
