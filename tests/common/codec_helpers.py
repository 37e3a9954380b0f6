"""Shared constants and message builders of the codec tests (test_codec_*.py)."""

from __future__ import annotations

import numpy as np

from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message

CB = default_codebook()
FMT = PayloadFormat()
FMT_NO_VAR = PayloadFormat(transmit_variance=False)
MAP = (64, 64)


def make_message(theta: int, mean, variance, *, sensor_id=1, t=7, position=(10, 20)
                 ) -> SensorMessage:
    """A SensorMessage of template ``theta`` (Sensor 1, round 7, at (10, 20) by default)."""
    return SensorMessage(sensor_id, t, position, theta, np.asarray(mean), variance)


FORMATS = [
    FMT,
    FMT_NO_VAR,
    PayloadFormat(n_m=2),
    PayloadFormat(n_m=64, n_a=4),
    PayloadFormat(n_m=16, n_a=8, transmit_variance=False),
    PayloadFormat(n_m=10, n_a=5),
]


def valid_payload(theta: int = 3, fmt: PayloadFormat = FMT) -> bytes:
    """The encoded bytes of a well-formed message of template ``theta`` in format ``fmt``."""
    k = CB.template(theta).k
    msg = make_message(theta, np.linspace(0, 1, k), np.linspace(0, 0.25, k))
    return encode_message(msg, CB, fmt)
