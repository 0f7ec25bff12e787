"""``cospec label serve DIR``: the labelling page for a run directory's waiting rollouts."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``label`` command and its ``serve`` sub-command."""
    parser = subparsers.add_parser(
        "label",
        help="label rollouts by hand",
        description="Label the rollouts a run is waiting for.",
    )
    sub = parser.add_subparsers(dest="label_command", metavar="SUBCOMMAND", required=True)
    serve = sub.add_parser(
        "serve",
        help="serve the labelling page for a run directory",
        description=(
            "Serve the labelling page for the rollouts waiting in DIR/to_label/. Labels are "
            "saved the moment they are given; a run waiting with --labeler web or folder goes "
            "on once every trace is labelled. Listening beyond 127.0.0.1 needs a token, "
            "generated and printed when not given."
        ),
    )
    serve.add_argument("dir", metavar="DIR", type=Path, help="run directory (or its to_label/)")
    serve.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default %(default)s)"
    )
    serve.add_argument("--port", type=int, default=None, help="port (default 8765)")
    serve.add_argument("--token", default=None, help="token every request must carry")
    serve.add_argument(
        "--labeller", default=None, help="name recorded with labels (default: login)"
    )
    serve.set_defaults(func=_serve)


def _run_dir(path: Path) -> Path:
    from cospec.errors import ConfigError
    from cospec.labeling.store import find_batches

    path = path.expanduser()
    if not path.is_dir():
        raise ConfigError(f"DIR {path} is not a directory")
    if path.name == "to_label":
        path = path.parent
    elif path.parent.name == "to_label" and path.name.startswith("iter_"):
        path = path.parent.parent
    if not (path / "to_label").is_dir() and not find_batches(path):
        print(f"cospec: {path} has no to_label/ yet; the page waits for the run to write one")
    return path


def _serve(args: argparse.Namespace) -> int:
    from cospec.labeling.protocol import default_labeller
    from cospec.labeling.store import LabelBatch, find_batches
    from cospec.labeling.web.server import DEFAULT_PORT, LabelServer

    run_dir = _run_dir(args.dir)
    for label_dir in find_batches(run_dir).values():
        LabelBatch(label_dir)  # a damaged batch is reported now, naming its file
    server = LabelServer(
        run_dir,
        host=args.host,
        port=DEFAULT_PORT if args.port is None else args.port,
        token=args.token,
        labeller=args.labeller or default_labeller(),
    )
    batches = find_batches(run_dir)
    what = f"iterations {', '.join(map(str, batches))}" if batches else "no batches yet"
    print(f"cospec: labelling page for {run_dir} ({what})", flush=True)
    print(f"cospec: open {server.url}", flush=True)
    if server.token:
        if not server.loopback:
            print(
                "cospec: from another machine, use this machine's address in place of "
                f"{server.url.split('/')[2].rsplit(':', 1)[0]}",
                flush=True,
            )
        print("cospec: every request must carry the token; press Ctrl-C to stop", flush=True)
    else:
        print("cospec: press Ctrl-C to stop", flush=True)
    server.serve_forever()
    return 0
