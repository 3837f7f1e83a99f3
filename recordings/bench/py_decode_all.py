"""Decode every message of an MCAP with Python mcap-ros2-support; print bytes/s."""
import os
import sys
import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

path = sys.argv[1]
start = time.perf_counter()
n = 0
with open(path, "rb") as f:
    for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        n += 1
secs = time.perf_counter() - start
size = os.path.getsize(path)
print(f"{size / 1e6 / secs:.2f} {n} {secs:.3f}")
