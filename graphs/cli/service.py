"""The handlers of the calibration service's commands (their arguments: cli.parser): ``pbcal
serve`` and its tokens, and the client commands ``pbcal submit``, ``pbcal status`` and
``pbcal fetch`` (graphs.service)."""

import argparse
import ipaddress
import json
import os
import sys
from pathlib import Path

DEFAULT_DATA = "pbcal-service"          # --data: the service's folder, in the current folder


def _data(args: argparse.Namespace) -> Path:
    return Path(args.data or os.environ.get("PBCAL_SERVICE_DATA") or DEFAULT_DATA).absolute()


def cmd_serve(args: argparse.Namespace) -> int:
    """Serve the API and the dashboard until SIGINT or SIGTERM (graphs.service.app): the port
    checked and the Dask cluster started (and the jobs a previous server left taken up)
    before the first request is taken."""
    if not 1 <= args.port <= 65535:
        raise ValueError(f"serve: --port must lie in [1, 65535], got {args.port}")
    import logging
    import socket

    import uvicorn

    from ..history.schema import is_url, split_password
    from ..history.store import database_name
    from ..service.app import create_app
    from ..service.server import Config, Service
    from . import Terminated
    data = _data(args)
    history = args.history or os.environ.get("PBCAL_HISTORY_URL") or str(data / "history.sqlite")
    if args.history and is_url(args.history) and split_password(args.history)[1] is not None:
        print("pbcal: warning: --history holds a password, which every user of this machine can read on the command "
              "line; give the URL in $PBCAL_HISTORY_URL, or the password in $PGPASSWORD or ~/.pgpass",
              file=sys.stderr, flush=True)
    with socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((args.host, args.port))
        except OSError as exc:
            raise ValueError(f"serve: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
    service = Service(Config(data=data, history=history, scheduler=args.scheduler, workers=args.workers or 2,
                             max_upload_bytes=args.max_upload_mb << 20))
    logging.basicConfig(level=logging.WARNING, format="pbcal serve: %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("pbcal.serve").setLevel(logging.INFO)
    try:
        loopback = ipaddress.ip_address(args.host).is_loopback
    except ValueError:
        loopback = args.host == "localhost"
    if not loopback:
        print(f"pbcal: warning: serving on {args.host}, not on the loopback interface: tokens travel unencrypted "
              f"unless a TLS proxy stands in front", file=sys.stderr, flush=True)
    try:
        try:
            service.start()
        except OSError as exc:                           # the scheduler unreachable, the cluster not started
            raise ValueError(f"serve: the Dask cluster could not be started or reached: {exc}") from None
        print(f"pbcal serve: http://{args.host}:{args.port}/ (data {data}, history {database_name(history)}, "
              + (f"scheduler {args.scheduler})" if args.scheduler else f"{args.workers or 2} local Dask worker(s))"),
              file=sys.stderr, flush=True)
        # h11: a request line or headers beyond 16 KiB are refused (400) before they are parsed
        uvicorn.run(create_app(service), host=args.host, port=args.port, log_level="warning", access_log=False,
                    server_header=False, http="h11", h11_max_incomplete_event_size=16 * 1024)
    except (KeyboardInterrupt, Terminated) as exc:        # uvicorn stopped the server, then raised the signal again
        print(f"pbcal serve: stopped ({'SIGINT' if isinstance(exc, KeyboardInterrupt) else 'SIGTERM'})",
              file=sys.stderr)
    finally:
        service.close()
    return 0


def cmd_token(args: argparse.Namespace) -> int:
    """pbcal serve token add|remove|list (graphs.service.tokens)."""
    from ..service.tokens import add_token, list_tokens, remove_token
    data = _data(args)
    if args.token_action == "add":
        data.mkdir(mode=0o700, parents=True, exist_ok=True)
        print(add_token(data, args.name, args.role))           # the token, and only it, on stdout
    elif args.token_action == "remove":
        remove_token(data, args.name)
        print(f"removed the token of {args.name}", file=sys.stderr)
    else:
        for t in list_tokens(data):
            print(f"{t['name']}\t{t['role']}\t{t['created']}")
    return 0


def cmd_stop(args: argparse.Namespace) -> int:
    """pbcal serve stop: SIGTERM to the server holding the data folder's lock, then wait for
    it to let the lock go (graphs.service.server.stop_server)."""
    from ..service.server import stop_server
    pid = stop_server(_data(args))
    print(f"pbcal serve: stopped the server of {_data(args)} (pid {pid})", file=sys.stderr)
    return 0


def _client(args: argparse.Namespace) -> tuple[str, str | None]:
    server = args.server or os.environ.get("PBCAL_SERVER")
    if not server:
        raise ValueError(f"{args.command}: give --server URL (or set PBCAL_SERVER)")
    return server, args.token or os.environ.get("PBCAL_TOKEN")


def cmd_submit(args: argparse.Namespace) -> int:
    from ..service.client import submit
    doc = submit(*_client(args), args.job, args.wait_server)
    print(doc["id"])
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from ..service.client import status
    doc = status(*_client(args), args.id, args.wait)
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    p = doc["progress"]
    print(f"job {doc['id']}: {doc['state']} ({doc['kind']} {doc['job_name']} of {doc['sensor']}, by {doc['owner']}, "
          f"attempt {doc['attempt']})"
          + (f"; iteration {p['iteration']}, cost {p['cost']:.6g}" if p and p["cost"] is not None else "")
          + (f"; history run {doc['run_id']}" if doc["run_id"] is not None else "")
          + (f"; {doc['message']}" if doc["message"] else ""))
    return 0


def cmd_fetch(args: argparse.Namespace) -> int:
    from pbcal.scenarios.outputs import atomic_folder, hold_output
    from ..service.client import fetch
    server, token = _client(args)
    out = os.path.abspath(args.out)
    hold_output(args, out, "fetch")
    with atomic_folder(out, "fetch", args.force, detail=f"job {args.id} of {server}") as tmp:
        fetch(server, token, args.id, tmp)
    print(f"fetched the result of job {args.id} into {out}", file=sys.stderr)
    return 0
