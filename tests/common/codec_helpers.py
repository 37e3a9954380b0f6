"""Shared constants and message builders of the codec tests (test_codec_*.py)."""

from __future__ import annotations

import numpy as np

from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message

CB = default_codebook()
FMT = PayloadFormat()
FMT_NO_VAR = PayloadFormat(transmit_variance=False)
MAP = (64, 64)


def _msg(theta: int, mean, variance, *, sensor_id=1, t=7, position=(10, 20)) -> SensorMessage:
    return SensorMessage(sensor_id, t, position, theta, np.asarray(mean), variance)


FORMATS = [
    FMT,
    FMT_NO_VAR,
    PayloadFormat(n_m=2),
    PayloadFormat(n_m=64, n_a=4),
    PayloadFormat(n_m=16, n_a=8, transmit_variance=False),
    PayloadFormat(n_m=10, n_a=5),
]


def _valid(theta: int = 3, fmt: PayloadFormat = FMT) -> bytes:
    k = CB.template(theta).k
    return encode_message(_msg(theta, np.linspace(0, 1, k), np.linspace(0, 0.25, k)), CB, fmt)
