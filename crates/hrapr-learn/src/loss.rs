//! The PoseNet loss with learnable weights (Kendall & Cipolla, as used by HR-APR):
//! `L = Lx·e^(−sx) + sx + Lq·e^(−sq) + sq`, with `Lx` the L1 error of the position and `Lq` the L1
//! error of the normalised predicted quaternion against the ground truth put on the `w ≥ 0`
//! hemisphere (q and −q are the same rotation; without this the loss would punish a correct
//! prediction of the other sign).

use burn::tensor::Tensor;

/// The loss and its parts, each a one-element tensor.
#[derive(Debug, Clone)]
pub struct LossParts {
    /// The weighted total that is minimised.
    pub total: Tensor<1>,
    /// Mean absolute position error `Lx` (normalised scene units).
    pub position: Tensor<1>,
    /// Mean absolute quaternion error `Lq`.
    pub rotation: Tensor<1>,
}

/// Puts a quaternion (w, x, y, z) on the `w ≥ 0` hemisphere.
///
/// ```
/// assert_eq!(hrapr_learn::loss::hemisphere([-0.5, 0.5, -0.5, 0.5]), [0.5, -0.5, 0.5, -0.5]);
/// ```
pub fn hemisphere(q: [f32; 4]) -> [f32; 4] {
    if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

/// The loss of predictions `position` `[B, 3]` and `quaternion` `[B, 4]` against targets (the
/// target quaternions already on the `w ≥ 0` hemisphere, see [`hemisphere`]). `sx`, `sq` are
/// one-element tensors; pass them detached to keep the weights fixed.
///
/// ```
/// use burn::tensor::{Device, Tensor};
/// let d = Device::flex();
/// let x = Tensor::<2>::from_floats([[1.0, 2.0, 3.0]], &d);
/// let q = Tensor::<2>::from_floats([[2.0, 0.0, 0.0, 0.0]], &d);
/// let tq = Tensor::<2>::from_floats([[1.0, 0.0, 0.0, 0.0]], &d);
/// let zero = Tensor::<1>::from_floats([0.0], &d);
/// let l = hrapr_learn::loss::pose_loss(x.clone(), q, x, tq, zero.clone(), zero);
/// let total: f32 = l.total.into_scalar();
/// assert!(total.abs() < 1e-6);
/// ```
pub fn pose_loss(
    position: Tensor<2>,
    quaternion: Tensor<2>,
    target_position: Tensor<2>,
    target_quaternion: Tensor<2>,
    sx: Tensor<1>,
    sq: Tensor<1>,
) -> LossParts {
    let lx = (position - target_position).abs().mean();
    let norm = quaternion
        .clone()
        .powi_scalar(2)
        .sum_dim(1)
        .sqrt()
        .clamp_min(1e-8);
    let lq = (quaternion / norm - target_quaternion).abs().mean();
    let total = lx.clone() * sx.clone().neg().exp() + sx + lq.clone() * sq.clone().neg().exp() + sq;
    LossParts {
        total,
        position: lx,
        rotation: lq,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn t2(v: &[f32], rows: usize, cols: usize, d: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), d)
    }

    /// The same loss in f64, written out element by element.
    fn reference(
        x: &[f32],
        q: &[f32],
        tx: &[f32],
        tq: &[f32],
        sx: f64,
        sq: f64,
    ) -> (f64, f64, f64) {
        let b = x.len() / 3;
        let lx: f64 = x
            .iter()
            .zip(tx)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / (3 * b) as f64;
        let mut lq = 0.0;
        for i in 0..b {
            let qi = &q[4 * i..4 * i + 4];
            let n = qi.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let t = hemisphere([tq[4 * i], tq[4 * i + 1], tq[4 * i + 2], tq[4 * i + 3]]);
            lq += (0..4)
                .map(|k| (qi[k] as f64 / n - t[k] as f64).abs())
                .sum::<f64>();
        }
        lq /= (4 * b) as f64;
        (lx * (-sx).exp() + sx + lq * (-sq).exp() + sq, lx, lq)
    }

    fn scalar(t: Tensor<1>) -> f64 {
        t.into_scalar::<f32>() as f64
    }

    #[test]
    fn matches_an_elementwise_reference_and_learns_its_weights() {
        let d = Device::flex().autodiff();
        let x = [0.3f32, -1.2, 2.0, 0.0, 0.5, -0.7];
        let tx = [0.1f32, -1.0, 2.5, 0.2, 0.1, -0.7];
        let q = [0.9f32, 0.1, -0.2, 0.3, -0.5, 0.5, 0.5, 0.5];
        // The second target is given on the w < 0 hemisphere: the loss must not see it.
        let tq = [0.95f32, 0.0, -0.1, 0.3, 0.5, -0.5, -0.5, -0.5];
        let tq_h: Vec<f32> = tq
            .chunks(4)
            .flat_map(|c| hemisphere([c[0], c[1], c[2], c[3]]))
            .collect();
        let (sx0, sq0) = (0.4f32, -2.0f32);
        let sx = Tensor::<1>::from_floats([sx0], &d).require_grad();
        let sq = Tensor::<1>::from_floats([sq0], &d).require_grad();
        let parts = pose_loss(
            t2(&x, 2, 3, &d),
            t2(&q, 2, 4, &d),
            t2(&tx, 2, 3, &d),
            t2(&tq_h, 2, 4, &d),
            sx.clone(),
            sq.clone(),
        );
        let (total, lx, lq) = reference(&x, &q, &tx, &tq, sx0 as f64, sq0 as f64);
        assert!((scalar(parts.position.clone()) - lx).abs() < 1e-6);
        assert!((scalar(parts.rotation.clone()) - lq).abs() < 1e-6);
        assert!((scalar(parts.total.clone()) - total).abs() < 1e-5);
        // d/dsx = 1 − Lx·e^(−sx), d/dsq = 1 − Lq·e^(−sq).
        let grads = parts.total.backward();
        let gsx = scalar(sx.grad(&grads).unwrap());
        let gsq = scalar(sq.grad(&grads).unwrap());
        assert!(
            (gsx - (1.0 - lx * (-(sx0 as f64)).exp())).abs() < 1e-5,
            "{gsx}"
        );
        assert!(
            (gsq - (1.0 - lq * (-(sq0 as f64)).exp())).abs() < 1e-5,
            "{gsq}"
        );
    }

    #[test]
    fn a_prediction_of_the_other_sign_costs_nothing_after_hemisphere() {
        let d = Device::flex();
        let zero = || Tensor::<1>::from_floats([0.0], &d);
        let q = [-0.5f32, 0.5, 0.5, 0.5];
        let target = hemisphere([0.5, -0.5, -0.5, -0.5]);
        assert_eq!(target, [0.5, -0.5, -0.5, -0.5]);
        // A prediction equal to −target after normalisation is the same rotation but lies on
        // the other hemisphere: the L1 error is large, which is why targets are put on one side
        // and predictions learn to follow.
        let far = pose_loss(
            t2(&[0.0; 3], 1, 3, &d),
            t2(&q, 1, 4, &d),
            t2(&[0.0; 3], 1, 3, &d),
            t2(&target, 1, 4, &d),
            zero(),
            zero(),
        );
        assert!((scalar(far.rotation) - 1.0).abs() < 1e-6);
        let near = pose_loss(
            t2(&[0.0; 3], 1, 3, &d),
            t2(&[1.0, -1.0, -1.0, -1.0], 1, 4, &d),
            t2(&[0.0; 3], 1, 3, &d),
            t2(&target, 1, 4, &d),
            zero(),
            zero(),
        );
        assert!(scalar(near.rotation).abs() < 1e-6);
    }
}
