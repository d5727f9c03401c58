"""A plant-link client in Python (what the native firmware's HAL does in C): tests speak the socket with it."""

import socket
import time


class PlantClient:
    def __init__(self, path: str, timeout: float = 30.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)  # the first SENSE of a MuJoCo plant may take a while
        self.sock.connect(path)
        self.buffer = b""
        self.round_trips: list[float] = []  # s per request

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def line(self) -> str:
        while b"\n" not in self.buffer:
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("the plant closed the link")
            self.buffer += data
        line, self.buffer = self.buffer.split(b"\n", 1)
        return line.decode("ascii")

    def request(self, text) -> str:
        start = time.perf_counter()
        self.send_raw((text if isinstance(text, bytes) else text.encode("ascii")) + b"\n")
        reply = self.line()
        self.round_trips.append(time.perf_counter() - start)
        return reply

    def sense(self, t_ms: int, moving: str, positions) -> dict:
        reply = self.request(f"SENSE {t_ms} {moving} " + " ".join(str(int(p)) for p in positions))
        assert reply.startswith("OK "), reply
        return dict(word.partition("=")[::2] for word in reply.split()[1:])

    def close(self) -> None:
        self.sock.close()
