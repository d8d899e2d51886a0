"""The daemon's impairment, watchdog and arm configuration from flags and TOML."""

from __future__ import annotations

from pathlib import Path

import pytest

from emulator.config import ConfigError, load, parser
from protocol.lab import ImpairmentSpec


def arms(*argv: str) -> list[tuple[str, ImpairmentSpec, ImpairmentSpec]]:
    return [(a.ip, a.uplink, a.downlink) for a in load(list(argv)).arms]


def test_unprefixed_flags_mean_both_directions_and_a_named_direction_wins() -> None:
    ((_, up, down),) = arms(
        "--latency-ms", "40", "--jitter-ms", "5", "--jitter-distribution", "pareto",
        "--correlation-pct", "25", "--loss-pct", "2", "--duplicate-pct", "1", "--reorder",
        "--downlink-delay-ms", "10", "--downlink-no-reorder", "--uplink-loss-gemodel", "1", "30",
        "90", "0.5",
    )  # fmt: skip
    both = dict(jitter_ms=5.0, distribution="pareto", correlation_pct=25.0, duplicate_pct=1.0)
    assert down == ImpairmentSpec(delay_ms=10.0, loss_pct=2.0, reorder=False, **both)  # type: ignore[arg-type]
    assert up == ImpairmentSpec(
        delay_ms=40.0,
        loss_model="gilbert_elliott",
        loss_pct=2.0,  # kept, but ignored by the gilbert_elliott model
        ge_p_pct=1.0,
        ge_r_pct=30.0,
        ge_loss_bad_pct=90.0,
        ge_loss_good_pct=0.5,
        reorder=True,
        **both,  # type: ignore[arg-type]
    )


def test_gemodel_defaults_follow_netem() -> None:
    ((_, up, down),) = arms("--loss-gemodel", "2")
    assert up == down
    assert (up.loss_model, up.ge_p_pct, up.ge_r_pct) == ("gilbert_elliott", 2.0, 100.0)
    assert (up.ge_loss_bad_pct, up.ge_loss_good_pct) == (100.0, 0.0)
    with pytest.raises(ConfigError, match="P \\[R"):
        load(["--loss-gemodel", "1", "2", "3", "4", "5"])
    with pytest.raises(ConfigError, match="choose one loss model"):
        load(["--loss-pct", "1", "--loss-gemodel", "1"])


@pytest.mark.parametrize(
    "argv",
    [
        ["--loss-pct", "101"],
        ["--jitter-ms", "-1"],
        ["--uplink-duplicate-pct", "x"],
        ["--jitter-distribution", "cauchy"],
    ],
)
def test_bad_flag_values_are_refused(argv: list[str]) -> None:
    with pytest.raises(ConfigError):
        load(argv)


def test_toml_tables_then_arm_tables_then_flags(tmp_path: Path) -> None:
    config = tmp_path / "arms.toml"
    config.write_text(
        """
clock = "virtual"
seed = 7
watchdog = "idle"
watchdog_ms = 50
[impairment.both]
delay_ms = 5
[impairment.uplink]
jitter_ms = 2
[[arm]]
ip = "127.0.0.2"
[[arm]]
ip = "127.0.0.3"
plant = "double-integrator"
[arm.impairment.downlink]
loss_model = "gilbert_elliott"
ge_p_pct = 1
ge_r_pct = 25
"""
    )
    cfg = load(["--config", str(config)])
    assert (cfg.clock, cfg.seed, cfg.watchdog, cfg.watchdog_ms) == ("virtual", 7, "idle", 50)
    a, b = cfg.arms
    assert (a.ip, a.plant, b.ip, b.plant) == ("127.0.0.2", "wxai", "127.0.0.3", "double-integrator")
    assert a.uplink == ImpairmentSpec(delay_ms=5.0, jitter_ms=2.0) == b.uplink
    assert a.downlink == ImpairmentSpec(delay_ms=5.0)
    assert b.downlink == ImpairmentSpec(
        delay_ms=5.0, loss_model="gilbert_elliott", ge_p_pct=1.0, ge_r_pct=25.0
    )
    # Flags win over every table, for every arm.
    cfg = load(["--config", str(config), "--downlink-latency-ms", "0", "--plant", "wxai"])
    assert [a.downlink.delay_ms for a in cfg.arms] == [0.0, 0.0]
    assert cfg.arms[1].downlink.loss_model == "gilbert_elliott"
    assert [a.plant for a in cfg.arms] == ["wxai", "wxai"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("latency_ms = 40", "latency_ms: unknown key"),
        ("[impairment.sideways]\ndelay_ms = 1", "expected tables named"),
        ("[impairment.uplink]\ndelay = 1", "bad.toml:2: impairment.uplink.delay: unknown key"),
        ("[impairment.uplink]\nloss_pct = 200", "loss_pct"),
        ('[[arm]]\nip = "127.0.0.2"\ncolour = "red"', "arm\\[0\\]"),
        ('[[arm]]\nip = "not-an-ip"', "expected an IPv4 address"),
        ('[[arm]]\nip = "127.0.0.2"\n[[arm]]\nip = "127.0.0.2"', "its own address"),
        ("clock = [", "--config"),
    ],
)
def test_bad_toml_is_refused_with_a_reason(tmp_path: Path, text: str, message: str) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load(["--config", str(config)])


def test_many_arm_flags_and_toml_list() -> None:
    assert [ip for ip, _, _ in arms("--arm-ip", "127.0.0.2", "--arm-ip", "127.0.0.3")] == [
        "127.0.0.2",
        "127.0.0.3",
    ]
    with pytest.raises(ConfigError, match="its own address"):
        load(["--arm-ip", "127.0.0.2", "--arm-ip", "127.0.0.2"])


def test_help_documents_the_watchdog_default_and_the_netem_flags() -> None:
    text = " ".join(parser().format_help().split())
    assert "Default hold, like the vendor's firmware 1.11" in text
    assert "losing TCP always idles the joints" in text
    for flag in ("--loss-gemodel", "--uplink-correlation-pct", "--downlink-duplicate-pct"):
        assert flag in text
    assert "--no-reorder" in text and "[[arm]]" in text
