"""Reliability and security checks of the CloudVision server (GitHub issue 7).

Shared by ``bench/reliability.py`` (the figures of docs/RELIABILITY.md) and
``tests/reliability/`` (short versions of the same runs). Every server this package starts is
a real ``uvicorn`` process on a free port of 127.0.0.1, killed when its context ends.

    procs    start/stop/SIGKILL server processes, RSS from /proc, free ports
    serve    the server entry point those processes run (real engine, optional delays)
    data     toy map archives, query images and cameras, hostile payloads
    load     concurrent SDK clients: load and overload runs
    crash    SIGKILL during upload and ingest, then the store invariants
    corrupt  flip one byte per stored file kind, then what the server reports
    fuzz     schemathesis against the in-process app
"""
