"""Float64 NumPy references of the HACO networks and losses, written from DESIGN §3."""

from __future__ import annotations

import numpy as np


def f64(tree):
    if isinstance(tree, dict):
        return {k: f64(v) for k, v in tree.items()}
    return np.asarray(tree, np.float64)


def relu(x):
    return np.maximum(x, 0.0)


def actor_forward(params, obs, log_std_min=-20.0, log_std_max=2.0):
    """Mean and clipped log-std of the tanh-Gaussian actor."""
    mlp = f64(params)["params"]["MLP_0"]
    layers = sorted(mlp, key=lambda name: int(name.split("_")[-1]))
    x = np.asarray(obs, np.float64)
    for i, name in enumerate(layers):
        x = x @ mlp[name]["weight"].T + mlp[name]["bias"]  # weight (out, in)
        if i < len(layers) - 1:
            x = relu(x)
    act_dim = x.shape[-1] // 2
    return x[..., :act_dim], np.clip(x[..., act_dim:], log_std_min, log_std_max)


def policy_sample(params, obs, noise):
    """a = tanh(mu + sigma * noise) and log pi(a|s) with the change-of-variables term."""
    mean, log_std = actor_forward(params, obs)
    pre = mean + np.exp(log_std) * np.asarray(noise, np.float64)
    z = (pre - mean) / np.exp(log_std)
    log_gauss = np.sum(-0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi), axis=-1)
    action = np.tanh(pre)
    return action, log_gauss - np.sum(np.log(1.0 - action**2), axis=-1)


def critic_forward(params, obs, action):
    """Q_i(s, a) for every member i, as a plain MLP on the concatenation [s, a]: (M, B)."""
    p = f64(params)["params"]["members"]
    x_in = np.concatenate([np.asarray(obs, np.float64), np.asarray(action, np.float64)], -1)
    out = []
    for i in range(p["state_proj_weight"].shape[0]):  # weights (M, out, in)
        w1 = np.concatenate([p["state_proj_weight"][i], p["action_proj_weight"][i]], 1)
        x = relu(x_in @ w1.T + p["state_proj_bias"][i])
        hidden = sorted((k for k in p if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
        for name in hidden:
            x = relu(x @ p[name]["weight"][i].T + p[name]["bias"][i])
        out.append((x @ p["out"]["weight"][i].T + p["out"]["bias"][i])[:, 0])
    return np.stack(out)


def td_penalty(error, td_loss="mse", delta=1.0):
    """Elementwise TD penalty: 0.5 e^2, or Huber: 0.5 e^2 for |e| <= delta, else delta (|e| - delta / 2)."""
    e = np.asarray(error, np.float64)
    if td_loss == "mse":
        return 0.5 * e**2
    return np.where(np.abs(e) <= delta, 0.5 * e**2, delta * (np.abs(e) - 0.5 * delta))


def proxy_q_loss(q, q_target, batch, next_action, next_log_prob, alpha, gamma, w_cql, td_loss="mse", delta=1.0,
                 policy_action=None, pushed="agent", candidates=None):  # fmt: skip
    d = np.asarray(batch["terminated"], np.float64)
    I = np.asarray(batch["takeover"], np.float64)
    q_next = critic_forward(q_target, batch["next_obs"], next_action).min(0)
    y = gamma * (1 - d) * (q_next - alpha * np.asarray(next_log_prob, np.float64))
    q_b = critic_forward(q, batch["obs"], batch["behavior_action"])
    q_n = critic_forward(q, batch["obs"], batch["agent_action"])
    if pushed in ("policy", "both"):  # the conservative term pushes the policy's action down (or the mean of both)
        q_pi = critic_forward(q, batch["obs"], policy_action)
        q_n = q_pi if pushed == "policy" else 0.5 * (q_n + q_pi)
    elif pushed == "logsumexp":  # a soft maximum over a_n and the candidates, log-mean-exp form
        every = np.stack([q_n] + [critic_forward(q, batch["obs"], c) for c in candidates], axis=1)  # (M, C+1, B)
        top = every.max(axis=1)
        q_n = top + np.log(np.mean(np.exp(every - top[:, None]), axis=1))
    loss = 0.0
    for i in range(q_b.shape[0]):
        loss += np.mean(td_penalty(q_b[i] - y, td_loss, delta)) + w_cql * np.mean(I * (q_n[i] - q_b[i]))
    return loss


def intervention_q_loss(qc, qc_target, batch, next_action, gamma, agg, td_loss="mse", delta=1.0):
    d = np.asarray(batch["terminated"], np.float64)
    nxt = critic_forward(qc_target, batch["next_obs"], next_action)
    nxt = nxt.min(0) if agg == "min" else nxt.max(0)
    y = np.asarray(batch["intervention_cost"], np.float64) + gamma * (1 - d) * nxt
    qc_n = critic_forward(qc, batch["obs"], batch["agent_action"])
    return sum(np.mean(td_penalty(qc_n[i] - y, td_loss, delta)) for i in range(qc_n.shape[0]))


def policy_loss(actor, q, qc, obs, noise, alpha, agg):
    action, log_prob = policy_sample(actor, obs, noise)
    objective = alpha * log_prob - critic_forward(q, obs, action).min(0)
    if qc is not None:
        c = critic_forward(qc, obs, action)
        objective = objective + (c.min(0) if agg == "min" else c.max(0))
    return np.mean(objective), np.mean(log_prob)


def temperature_loss(log_alpha, log_prob, target_entropy):
    return -np.mean(log_alpha * (np.asarray(log_prob, np.float64) + target_entropy))


# ------------------------------------------------------------------------------ PVP (TD3)
def td3_action(params, obs):
    """TD3's deterministic action tanh(mu(s)) of the tanh-Gaussian actor's mean head."""
    return np.tanh(actor_forward(params, obs)[0])


def td3_target_action(target_params, next_obs, noise, noise_std, noise_clip):
    """clip(pi_targ(s') + clip(noise_std * noise, -noise_clip, noise_clip), -1, 1)."""
    smoothing = np.clip(noise_std * np.asarray(noise, np.float64), -noise_clip, noise_clip)
    return np.clip(td3_action(target_params, next_obs) + smoothing, -1.0, 1.0)


def pvp_critic_loss(q, q_target, batch, next_action, gamma, pv_weight, bound, stop_td):
    """Reward-free TD on every row (masked on takeover starts with stop_td) plus the proxy-value
    regression on takeover rows: Q(s, a_h) -> +bound, Q(s, a_n) -> -bound; summed over members,
    each term averaged over all B rows."""
    d = np.asarray(batch["terminated"], np.float64)
    I = np.asarray(batch["takeover"], np.float64)
    m = 1.0 - np.asarray(batch["takeover_start"], np.float64) if stop_td else np.ones_like(I)
    y = gamma * (1 - d) * critic_forward(q_target, batch["next_obs"], next_action).min(0)
    q_b = critic_forward(q, batch["obs"], batch["behavior_action"])
    q_n = critic_forward(q, batch["obs"], batch["agent_action"])
    loss = 0.0
    for i in range(q_b.shape[0]):
        loss += np.mean(m * 0.5 * (q_b[i] - y) ** 2)
        loss += pv_weight * np.mean(I * ((q_b[i] - bound) ** 2 + (q_n[i] + bound) ** 2))
    return loss


def pvp_actor_loss(actor, q, obs):
    """-mean Q_1(s, pi(s)), the first critic member."""
    return -np.mean(critic_forward(q, obs, td3_action(actor, obs))[0])
