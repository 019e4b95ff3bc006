import pytest

from haco_jax.config import ExperimentConfig, HACOConfig, SACConfig, detect_matmul_dtype


def test_defaults_are_the_papers_values():
    c = HACOConfig()
    assert (c.gamma, c.tau, c.actor_lr, c.critic_lr, c.alpha_lr) == (0.99, 0.005, 1e-4, 1e-4, 1e-4)
    assert (c.batch_size, c.learning_starts, c.cql_weight, c.initial_alpha) == (1024, 100, 10.0, 1.0)
    assert c.hidden_sizes == (256, 256) and c.takeover_fraction == 0.5
    assert c.cost_fn == "cosine" and c.use_intervention_q is True and c.q_int_aggregation == "min"
    assert c.resolved_target_entropy(2) == -2.0
    assert HACOConfig(target_entropy=-1.5).resolved_target_entropy(2) == -1.5
    # Stability switches: off by default (today's behaviour).
    assert c.grad_clip_norm == 10.0 and c.td_loss == "mse" and c.huber_delta == 1.0


@pytest.mark.parametrize(
    "field,value",
    [
        ("gamma", 1.0),
        ("gamma", -0.1),
        ("tau", 0.0),
        ("actor_lr", -1e-4),
        ("batch_size", 0),
        ("takeover_fraction", 1.5),
        ("cost_fn", "cos"),
        ("q_int_aggregation", "mean"),
        ("hidden_sizes", ()),
        ("initial_alpha", 0.0),
        ("use_intervention_q", "yes"),
        ("gamma", float("nan")),
        ("log_std_max", -30.0),
        ("matmul_dtype", "float16"),
        ("update_block", 0),
        ("grad_clip_norm", 0.0),
        ("grad_clip_norm", -1.0),
        ("grad_clip_norm", float("inf")),
        ("grad_clip_norm", "10"),
        ("td_loss", "l2"),
        ("td_loss", None),
        ("huber_delta", 0.0),
        ("huber_delta", float("nan")),
    ],
)
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        HACOConfig(**{field: value})


def test_matmul_dtype_auto_resolves_once_and_is_recorded():
    detected = detect_matmul_dtype()
    assert detected in ("bfloat16", "float32")
    assert HACOConfig().matmul_dtype == detected  # "auto" is resolved at construction
    assert HACOConfig(matmul_dtype="float32").matmul_dtype == "float32"
    assert SACConfig().matmul_dtype == "float32"  # the f32 reference learner
    saved = ExperimentConfig().to_dict()
    assert saved["haco"]["matmul_dtype"] == detected  # what config.json records
    assert ExperimentConfig.from_dict(saved).haco.matmul_dtype == detected


def test_stability_switches_parse_from_the_cli_and_round_trip_through_json():
    from haco_jax.cli import build_parser
    from haco_jax.config.flags import config_from_args

    args = build_parser().parse_args(
        ["train", "--haco.grad_clip_norm", "10", "--haco.td_loss", "huber", "--haco.huber_delta", "2.5"]
    )
    config = config_from_args(args)
    assert config.haco.grad_clip_norm == 10.0 and isinstance(config.haco.grad_clip_norm, float)
    assert config.haco.td_loss == "huber" and config.haco.huber_delta == 2.5
    assert ExperimentConfig.from_dict(config.to_dict()).haco == config.haco
    off = config_from_args(build_parser().parse_args(["train", "--haco.grad_clip_norm", "none"]))
    assert off.haco.grad_clip_norm is None
    assert HACOConfig(grad_clip_norm=3).grad_clip_norm == 3.0  # ints (e.g. from JSON) become floats
