"""Decode every message of an MCAP with Python mcap + mcap-ros2-support and print JSON lines.

Used by the interop tests as the independent reference decoder; also made cdr_test.expected.json:
    python py_decode.py ../../../../shared/testdata/rosbag2/rosbag2_tests/resources/mcap/cdr_test/cdr_test_0.mcap
"""
import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(v):
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else str(v)
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    if hasattr(v, "tolist"):
        return plain(v.tolist())
    return {k: plain(x) for k, x in vars(v).items()}


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            print(json.dumps({"topic": channel.topic, "log_time": message.log_time, "sequence": message.sequence,
                              "value": plain(decoded)}))


if __name__ == "__main__":
    main(sys.argv[1])
