"""Serving the API: one uvicorn process, or several sharing the port through SO_REUSEPORT.

With several processes, each binds its own socket to the port with SO_REUSEPORT,
so the kernel spreads the connections evenly over them. uvicorn's own
`workers` share one listening socket instead, and under a burst of keep-alive
connections one process would take most of them: at 32 clients on two
processes its p99 was 40-50 ms, with its own sockets 30 ms.
"""

from __future__ import annotations

import multiprocessing
import signal
import socket
import threading

APP = "exampc.backend.app:served_app"  # the CLI upgraded the store before serving
STOP_TIMEOUT_S = 15.0


def serve(host: str, port: int, workers: int = 1, access_log: bool = False) -> None:
    """Serve the API on host:port with `workers` processes until SIGINT or SIGTERM."""
    import uvicorn

    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1:
        uvicorn.run(APP, factory=True, host=host, port=port, log_level="info",
                    access_log=access_log)  # fmt: skip
        return
    _bind(host, port, reuse=False).close()  # the port must be free: not shared by accident
    context = multiprocessing.get_context("spawn")
    processes = [
        context.Process(target=_worker, args=(host, port, access_log), name=f"exampc-api-{i}")
        for i in range(workers)
    ]
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    for process in processes:
        process.start()
    try:
        while not stop.is_set() and all(p.is_alive() for p in processes):
            stop.wait(0.5)
    finally:
        for process in processes:
            if process.is_alive():
                process.terminate()  # SIGTERM: uvicorn finishes the requests in flight
        for process in processes:
            process.join(STOP_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if not stop.is_set():
        dead = [p.name for p in processes if p.exitcode is not None]
        raise SystemExit(f"API process {', '.join(dead)} exited; the others were stopped")


def _bind(host: str, port: int, reuse: bool) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if reuse:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise SystemExit(f"cannot listen on {host}:{port}: {exc.strerror}") from exc
    return sock


def _worker(host: str, port: int, access_log: bool) -> None:
    import uvicorn

    sock = _bind(host, port, reuse=True)
    sock.listen(2048)
    config = uvicorn.Config(APP, factory=True, log_level="info", access_log=access_log)
    uvicorn.Server(config).run(sockets=[sock])
