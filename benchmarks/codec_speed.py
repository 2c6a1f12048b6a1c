"""Encode/decode time per frame: `dbc.FrameCodec` against cantools, and what names cost.

Usage: python benchmarks/codec_speed.py [--number N] [--repeat R]

Prints the best of R runs of N calls, in microseconds per frame: encode and decode against
cantools' own, then `decode` (the frame's NamedTuple, read by name: `fb.position_actual`)
against the same decode returning a plain tuple and against `decode_into` (the values stored
as attributes of an object), all measured in one run.
"""

from __future__ import annotations

import argparse
import timeit
from collections.abc import Callable, Sequence

from dbc import Number, load_contract

#: Frame name and physical values in signal order.
CASES: tuple[tuple[str, tuple[Number, ...]], ...] = (
    ("TPDO1_N1", (0x1237, -123_456, 500)),
    ("CTRL_ASMPID", (1.25, 93.0, 930.0, 0.058)),
    ("EMCY_N1", (0x8611, 0x80, 0x12_3456_789A)),
)


def _best_us(call: Callable[[], object], number: int, repeat: int) -> float:
    return min(timeit.repeat(call, number=number, repeat=repeat)) / number * 1e6


def _measure(name: str, values: tuple[Number, ...], number: int, repeat: int) -> str:
    """One table row: this codec and cantools on the same frame and values."""
    contract = load_contract()
    codec = contract.codec(name)
    message = contract.db.get_message_by_name(name)
    signals = dict(zip(codec.signal_names, values, strict=True))
    data = codec.encode(values)
    assert data == message.encode(signals)
    slow_number = max(1, number // 10)
    ours_encode = _best_us(lambda: codec.encode(values), number, repeat)
    ours_decode = _best_us(lambda: codec.decode(data), number, repeat)
    theirs_encode = _best_us(lambda: message.encode(signals), slow_number, repeat)
    theirs_decode = _best_us(lambda: message.decode(data), slow_number, repeat)
    path = "struct" if codec.struct_format else "bits"
    return (
        f"{name:<12} {path:<6} {ours_encode:>10.3f} {theirs_encode:>9.3f} "
        f"{theirs_encode / ours_encode:>5.1f} {ours_decode:>10.3f} {theirs_decode:>9.3f} "
        f"{theirs_decode / ours_decode:>5.1f}"
    )


def _names_row(name: str, values: tuple[Number, ...], number: int, repeat: int) -> str:
    """One row: the NamedTuple decode, the same decode to a plain tuple, decode_into."""
    codec = load_contract().codec(name)
    data = codec.encode(values)
    plain = codec._decode_raw  # the generated decode without the NamedTuple, for comparison
    target = type("Feedback", (), {})()
    named_us = _best_us(lambda: codec.decode(data), number, repeat)
    tuple_us = _best_us(lambda: plain(data), number, repeat)
    into_us = _best_us(lambda: codec.decode_into(target, data), number, repeat)
    return (f"{name:<12} {named_us:>10.3f} {tuple_us:>10.3f} {named_us / tuple_us:>6.2f} "
            f"{into_us:>10.3f}")


def main(argv: Sequence[str] | None = None) -> None:
    """Runs the benchmark and prints one row per frame."""
    parser = argparse.ArgumentParser(description="FrameCodec vs cantools, us per frame")
    parser.add_argument("--number", type=int, default=50_000, help="calls per run")
    parser.add_argument("--repeat", type=int, default=5, help="runs, best one is reported")
    args = parser.parse_args(argv)
    header = ("frame", "path", "encode us", "cantools", "x", "decode us", "cantools", "x")
    print("{:<12} {:<6} {:>10} {:>9} {:>5} {:>10} {:>9} {:>5}".format(*header))
    for name, values in CASES:
        print(_measure(name, values, args.number, args.repeat))
    print()
    names_header = ("frame", "named us", "tuple us", "ratio", "into us")
    print("{:<12} {:>10} {:>10} {:>6} {:>10}".format(*names_header))
    for name, values in CASES:
        print(_names_row(name, values, args.number, args.repeat))


if __name__ == "__main__":
    main()
