"""Params: the paper's defaults, derived quantities (Eq. bit_abstr) and validation."""

from __future__ import annotations

import pytest

from common.codec import PayloadFormat
from common.params import DEFAULT_PARAMS, ConfigError, Params, load_params


def test_defaults_are_the_papers() -> None:
    p = DEFAULT_PARAMS
    assert (p.a, p.eps, p.v, p.gamma, p.beta) == (0.025, 0.501, 3.33, 0.9, 0.9)
    assert (p.n_m, p.n_a, p.actor_view, p.sensor_view, p.T) == (24, 4, 5, 7, 60)
    assert (p.start, p.goal) == ((6, 29), (43, 25))
    assert p.lam(49) == pytest.approx(2.45)


def test_bits_per_abstraction_eq_bit_abstr() -> None:
    # n^theta = k n_m + n_a (its one home: PayloadFormat.body_bits): full resolution
    # 49 * 24 + 4, rows 7 * 24 + 4
    fmt = PayloadFormat.from_params(DEFAULT_PARAMS)
    assert fmt.body_bits(49) == 1180
    assert fmt.body_bits(7) == 172
    # variance not transmitted: n_m halved
    assert PayloadFormat.from_params(DEFAULT_PARAMS.replace(transmit_variance=False)) \
        .body_bits(49) == 592


def test_toml_roundtrip(tmp_path) -> None:
    f = tmp_path / "m.toml"
    f.write_text("[params]\nell = 10\nstart = [1, 2]\nbeta = 1\ntransmit_variance = false\n")
    p = load_params(f)
    assert (p.ell, p.start, p.beta, p.transmit_variance) == (10, (1, 2), 1.0, False)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("gamma = 1.0", "'gamma'"),
        ("gamma = 0.99999", "must lie in (0, 0.999]"),
        ("actor_view = 1099511627777", "must be an odd integer in 1..63"),
        ("T = 30000000", "'T' must lie in 0..65535"),
        ("T = 65536", "'T' must lie in 0..65535"),
        ("eps = 2", "'eps'"),
        ("n_m = 23", "'n_m'"),
        ("sensor_view = 6", "'sensor_view'"),
        ("ell = 1.5", "'ell'"),
        ("start = [1]", "'start'"),
        ("transmit_variance = 1", "'transmit_variance'"),
        ("colour = 3", "unknown parameter 'colour'"),
        ("connectivity = 6", "'connectivity'"),
    ],
)
def test_bad_fields_name_the_file_and_field(tmp_path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError) as e:
        load_params(f)
    assert needle in str(e.value)
    assert str(f) in str(e.value)


def test_missing_and_garbled_files(tmp_path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_params(tmp_path / "nope.toml")
    f = tmp_path / "garbled.toml"
    f.write_bytes(b"\xff\xfe [[[")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_params(f)


def test_params_are_frozen() -> None:
    with pytest.raises(AttributeError):
        DEFAULT_PARAMS.a = 1.0  # type: ignore[misc]
    assert Params(ell=2).replace(ell=3).ell == 3


def test_deeply_nested_toml_is_a_config_error_not_a_recursion_error(tmp_path) -> None:
    f = tmp_path / "deep.toml"
    f.write_text("[params]\nx = " + "[" * 2000 + "]" * 2000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_params(f)


def test_the_largest_horizon_is_the_largest_round_a_payload_header_carries() -> None:
    """Sensors send at t = 0..T; the header's u16 round field must hold t = T."""
    import numpy as np

    from common.codebook import default_codebook
    from common.codec import CodecError, PayloadFormat, SensorMessage, encode_message
    from common.params import MAX_T

    cb, fmt = default_codebook(), PayloadFormat.from_params(DEFAULT_PARAMS)
    k = cb.template(1).k

    def msg(t: int) -> SensorMessage:
        return SensorMessage(sensor_id=1, t=t, position=(3, 3), theta=1,
                             mean=np.full(k, 0.5), variance=np.zeros(k))

    assert Params(T=MAX_T).T == MAX_T
    assert encode_message(msg(MAX_T), cb, fmt)
    with pytest.raises(CodecError, match="t must be an integer"):
        encode_message(msg(MAX_T + 1), cb, fmt)
