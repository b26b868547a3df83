//! Conditioning embeddings of the CDiT: diffusion step, time offset and the paper's action
//! embedding (eq. 5-6). Parameter names follow DiT/NWM (`mlp.0`, `mlp.2`) so PyTorch weights with
//! those names load.
//!
//! The embedding MLPs are Xavier-initialised, not N(0, 0.02) as in DiT: with DiT's init the summed
//! conditioning is ~0.01 in size and the adaLN layers learn to use the action very slowly; on the
//! moving-blob test world the action's effect on the predicted noise after 300 steps was ~10x
//! larger with Xavier init (the paper's formulation is unchanged).

use std::f64::consts::PI;

use tch::{nn, nn::Module, Kind, Tensor};

/// Xavier-uniform linear with zero bias, DiT's default initialisation for transformer linears.
pub(crate) fn xavier_linear(p: nn::Path, inp: i64, out: i64) -> nn::Linear {
    let bound = (6.0 / (inp + out) as f64).sqrt();
    nn::linear(
        p,
        inp,
        out,
        nn::LinearConfig {
            ws_init: nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    )
}

/// Linear with all-zero weights and bias (adaLN-Zero: every block starts as the identity).
pub(crate) fn zero_linear(p: nn::Path, inp: i64, out: i64) -> nn::Linear {
    nn::linear(
        p,
        inp,
        out,
        nn::LinearConfig {
            ws_init: nn::Init::Const(0.0),
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    )
}

/// DiT's sinusoidal embedding of a scalar per sample: `[cos(t f_i), sin(t f_i)]` with
/// `f_i = max_period^(-i/half)`. `t`: `[B]` (any numeric kind) -> `[B, dim]` float.
pub fn sinusoidal_embedding(t: &Tensor, dim: i64, max_period: f64) -> Tensor {
    let half = dim / 2;
    let device = t.device();
    let freqs =
        (Tensor::arange(half, (Kind::Float, device)) * (-(max_period.ln()) / half as f64)).exp();
    let args = t.to_kind(Kind::Float).unsqueeze(1) * freqs.unsqueeze(0);
    let emb = Tensor::cat(&[args.cos(), args.sin()], 1);
    if dim % 2 == 1 {
        Tensor::cat(&[emb, t.zeros_like().to_kind(Kind::Float).unsqueeze(1)], 1)
    } else {
        emb
    }
}

/// A scalar (diffusion step, or time offset in `dt_unit_s`) -> sinusoidal -> MLP(SiLU).
#[derive(Debug)]
pub struct ScalarEmbedder {
    fc1: nn::Linear,
    fc2: nn::Linear,
    frequency_dim: i64,
}

impl ScalarEmbedder {
    pub fn new(p: &nn::Path, hidden: i64, frequency_dim: i64) -> Self {
        let mlp = p / "mlp";
        Self {
            fc1: xavier_linear(&mlp / "0", frequency_dim, hidden),
            fc2: xavier_linear(&mlp / "2", hidden, hidden),
            frequency_dim,
        }
    }

    /// `t`: `[B]` -> `[B, hidden]`.
    pub fn forward(&self, t: &Tensor) -> Tensor {
        sinusoidal_embedding(t, self.frequency_dim, 10000.0)
            .apply(&self.fc1)
            .silu()
            .apply(&self.fc2)
    }
}

/// Paper eq. 6: `[sin(pi a / 2^l), cos(pi a / 2^l)]` for l = 0..L-1 of the normalised action
/// `a`: `[B, D]` -> `[B, 2 L D]` (ordered l-major, then sin block, cos block, then dimension).
pub fn action_fourier_features(a: &Tensor, frequencies: i64) -> Tensor {
    let mut parts = Vec::with_capacity(2 * frequencies as usize);
    for l in 0..frequencies {
        let x = a.to_kind(Kind::Float) * (PI / f64::powi(2.0, l as i32));
        parts.push(x.sin());
        parts.push(x.cos());
    }
    Tensor::cat(&parts, 1)
}

/// The action embedding e_a: multi-scale sin/cos features of the normalised 6-DoF action, then
/// an MLP to the hidden width.
#[derive(Debug)]
pub struct ActionEmbedder {
    fc1: nn::Linear,
    fc2: nn::Linear,
    frequencies: i64,
}

impl ActionEmbedder {
    pub const ACTION_DIM: i64 = 6;

    pub fn new(p: &nn::Path, hidden: i64, frequencies: i64) -> Self {
        let mlp = p / "mlp";
        Self {
            fc1: xavier_linear(&mlp / "0", 2 * frequencies * Self::ACTION_DIM, hidden),
            fc2: xavier_linear(&mlp / "2", hidden, hidden),
            frequencies,
        }
    }

    /// `action`: `[B, 6]`, already divided by the dataset scales -> `[B, hidden]`.
    pub fn forward(&self, action: &Tensor) -> Tensor {
        action_fourier_features(action, self.frequencies)
            .apply(&self.fc1)
            .silu()
            .apply(&self.fc2)
    }
}

impl Module for ActionEmbedder {
    fn forward(&self, xs: &Tensor) -> Tensor {
        ActionEmbedder::forward(self, xs)
    }
}

/// Paper eq. 5: translation and rotation divided by the dataset scales (per dimension).
pub fn normalise_action(a: &[f64; 6], scales: &[f64; 6]) -> [f32; 6] {
    std::array::from_fn(|i| (a[i] / scales[i]) as f32)
}

/// Normalised actions as a `[B, 6]` float tensor on `device`.
pub fn action_tensor(actions: &[[f64; 6]], scales: &[f64; 6], device: tch::Device) -> Tensor {
    let flat: Vec<f32> = actions
        .iter()
        .flat_map(|a| normalise_action(a, scales))
        .collect();
    Tensor::from_slice(&flat)
        .view([actions.len() as i64, 6])
        .to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourier_features_match_the_formula() {
        let a = Tensor::from_slice(&[0.5f32, -1.0, 0.25, 0.0, 2.0, 1.0]).view([1, 6]);
        let f = action_fourier_features(&a, 3);
        assert_eq!(f.size(), vec![1, 36]);
        let vals: Vec<f32> = Vec::<f32>::try_from(f.flatten(0, -1)).unwrap();
        let av = [0.5f64, -1.0, 0.25, 0.0, 2.0, 1.0];
        for l in 0..3 {
            for d in 0..6 {
                let x = PI * av[d] / 2f64.powi(l);
                let s = vals[(l as usize) * 12 + d] as f64;
                let c = vals[(l as usize) * 12 + 6 + d] as f64;
                assert!((s - x.sin()).abs() < 1e-6, "sin l={l} d={d}");
                assert!((c - x.cos()).abs() < 1e-6, "cos l={l} d={d}");
            }
        }
    }

    #[test]
    fn normalisation_divides_per_dimension() {
        let n = normalise_action(
            &[0.01, -0.02, 0.0, 0.1, 0.2, -0.3],
            &[0.01, 0.01, 0.01, 0.1, 0.1, 0.1],
        );
        let want = [1.0f32, -2.0, 0.0, 1.0, 2.0, -3.0];
        for i in 0..6 {
            assert!((n[i] - want[i]).abs() < 1e-6);
        }
    }

    #[test]
    fn sinusoidal_embedding_at_zero_is_cos_one_sin_zero() {
        let e = sinusoidal_embedding(&Tensor::from_slice(&[0i64, 5]), 8, 10000.0);
        assert_eq!(e.size(), vec![2, 8]);
        let v: Vec<f32> = Vec::<f32>::try_from(e.get(0)).unwrap();
        assert_eq!(v, vec![1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        let v: Vec<f32> = Vec::<f32>::try_from(e.get(1)).unwrap();
        assert!((v[0] - 5f32.cos()).abs() < 1e-6 && (v[4] - 5f32.sin()).abs() < 1e-6);
    }
}
