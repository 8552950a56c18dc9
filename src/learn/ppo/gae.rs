//! Generalised advantage estimation (Schulman et al. 2016) over a rollout of many envs.

/// The advantages of a rollout stored time-major (`t * envs + i`), by GAE(gamma, lambda):
/// `delta_t = r_t + gamma V(s_t+1) - V(s_t)`, `A_t = delta_t + gamma lambda A_t+1`.
///
/// `values` are the critic's at each step's observation, `last_values` at the observation
/// after the rollout's last step. Where an episode ends at step t (`ended[t]`), nothing is
/// carried back across the boundary, and V(s_t+1) is `end_values[t]`: 0 for a terminal state,
/// the critic's value of the last observation where the episode was only cut off by its
/// horizon (a truncation is no terminal state).
pub fn advantages(
    rewards: &[f32],
    values: &[f32],
    ended: &[bool],
    end_values: &[f32],
    last_values: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let envs = last_values.len();
    let steps = rewards.len() / envs.max(1);
    debug_assert!(
        [values.len(), ended.len(), end_values.len()]
            .iter()
            .all(|&n| n == rewards.len())
    );
    let mut out = vec![0.0f32; rewards.len()];
    for i in 0..envs {
        let mut carried = 0.0f32;
        for t in (0..steps).rev() {
            let k = t * envs + i;
            let (next_value, carry) = if ended[k] {
                (end_values[k], 0.0)
            } else if t + 1 == steps {
                (last_values[i], carried)
            } else {
                (values[k + envs], carried)
            };
            let delta = rewards[k] + gamma * next_value - values[k];
            carried = delta + gamma * lambda * carry;
            out[k] = carried;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f32], b: &[f32]) {
        assert!(
            a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6),
            "{a:?} against {b:?}"
        );
    }

    /// Worked by hand with gamma 0.9, lambda 0.8: gamma lambda = 0.72.
    #[test]
    fn advantages_match_values_worked_by_hand() {
        let (r, v) = ([1.0, 0.0, 2.0], [0.5, 0.4, 0.3]);
        let none = [false; 3];
        // t=2: 2 + 0.9 * 0.2 - 0.3 = 1.88; t=1: -0.13 + 0.72 * 1.88; t=0: 0.86 + 0.72 * A1.
        let a = advantages(&r, &v, &none, &[0.0; 3], &[0.2], 0.9, 0.8);
        close(&a, &[0.86 + 0.72 * 1.2236, -0.13 + 0.72 * 1.88, 1.88]);
        // A terminal state at t=1: nothing flows back from t=2, V(s_2) counts as 0.
        let ended = [false, true, false];
        let a = advantages(&r, &v, &ended, &[0.0; 3], &[0.2], 0.9, 0.8);
        close(&a, &[0.86 + 0.72 * -0.4, -0.4, 1.88]);
        // Cut off by the horizon at t=1, its last observation worth 1.0.
        let a = advantages(&r, &v, &ended, &[0.0, 1.0, 0.0], &[0.2], 0.9, 0.8);
        close(&a, &[0.86 + 0.72 * 0.5, 0.5, 1.88]);
    }

    /// Envs are independent columns of the time-major layout.
    #[test]
    fn each_env_is_its_own_column() {
        // Two envs, two steps: env 0 the first case above cut to two steps, env 1 all zeros.
        let r = [1.0, 0.0, 0.0, 0.0];
        let v = [0.5, 0.0, 0.4, 0.0];
        let a = advantages(&r, &v, &[false; 4], &[0.0; 4], &[0.3, 0.0], 0.9, 0.8);
        let a1 = 0.0 + 0.9 * 0.3 - 0.4;
        close(&a, &[0.86 + 0.72 * a1, 0.0, a1, 0.0]);
    }
}
