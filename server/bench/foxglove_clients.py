"""N Foxglove WebSocket clients (Python stdlib only), for server/bench/foxglove.sh.

    python3 foxglove_clients.py ws://127.0.0.1:PORT N SECONDS

Each client connects with the `foxglove.sdk.v1` subprotocol, reads `serverInfo` and the
advertisements, subscribes to every advertised channel, and reads (and discards) messages for
SECONDS. Prints one JSON line: clients, seconds, messages and bytes received in total, and the
/tf messages per second per client (so the run shows the clients really were fed).
"""
import base64
import json
import os
import socket
import struct
import sys
import threading
import time
from urllib.parse import urlparse


def recv_exact(sock, n):
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("closed")
        buf += chunk
    return buf


def read_frame(sock):
    head = recv_exact(sock, 2)
    opcode = head[0] & 0x0F
    n = head[1] & 0x7F
    if n == 126:
        n = struct.unpack(">H", recv_exact(sock, 2))[0]
    elif n == 127:
        n = struct.unpack(">Q", recv_exact(sock, 8))[0]
    return opcode, recv_exact(sock, n)


def send_text(sock, text):
    data = text.encode()
    mask = os.urandom(4)
    n = len(data)
    if n < 126:
        head = bytes([0x81, 0x80 | n])
    elif n < 65536:
        head = bytes([0x81, 0x80 | 126]) + struct.pack(">H", n)
    else:
        head = bytes([0x81, 0x80 | 127]) + struct.pack(">Q", n)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


def client(url, seconds, out, index):
    u = urlparse(url)
    sock = socket.create_connection((u.hostname, u.port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                  "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
    response = b""
    while b"\r\n\r\n" not in response:
        response += sock.recv(1)
    if b" 101 " not in response.split(b"\r\n")[0] or b"foxglove.sdk.v1" not in response:
        raise RuntimeError(f"client {index}: handshake refused: {response!r}")
    channels = {}
    subscribed = False
    messages = bytes_in = tf = 0
    tf_channel = None
    start = time.monotonic()
    sock.settimeout(1)
    while time.monotonic() - start < seconds:
        try:
            opcode, payload = read_frame(sock)
        except socket.timeout:
            continue
        if opcode == 1:
            msg = json.loads(payload)
            if msg.get("op") == "advertise":
                for c in msg["channels"]:
                    channels[c["id"]] = c["topic"]
                subs = [{"id": i, "channelId": cid} for i, cid in enumerate(channels)]
                tf_channel = next((i for i, cid in enumerate(channels) if channels[cid] == "/tf"), None)
                send_text(sock, json.dumps({"op": "subscribe", "subscriptions": subs}))
                subscribed = True
        elif opcode == 2 and subscribed and payload[:1] == b"\x01":
            messages += 1
            bytes_in += len(payload)
            if struct.unpack("<I", payload[1:5])[0] == tf_channel:
                tf += 1
        elif opcode == 8:
            break
    sock.close()
    out[index] = (messages, bytes_in, tf, time.monotonic() - start)


def main(url, n, seconds):
    out = [None] * n
    threads = [threading.Thread(target=client, args=(url, seconds, out, i), name=f"fx-{i}") for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done = [o for o in out if o]
    print(json.dumps({
        "clients": len(done),
        "seconds": seconds,
        "messages": sum(o[0] for o in done),
        "bytes": sum(o[1] for o in done),
        "tf_hz_per_client": round(sum(o[2] / o[3] for o in done) / max(1, len(done)), 1),
    }))
    return 0 if len(done) == n else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3])))
