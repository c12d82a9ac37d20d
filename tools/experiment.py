"""``handover experiment``: the thesis's study (LAB.md §6) through the distributed pipeline.

The study needs every pipeline service (world, bridges, classifier, detector, fusion). Until
all of them are built, this brings up what exists (router, recorder and any built services,
as separate processes, exactly as ``handover up`` does), checks that each is live and
answering status, prints the table, and exits with code 3 naming what is still missing.
"""

import argparse
import sys
import tempfile
import threading
import time

from common.logs import add_logging_arguments, setup_logging
from common.session import ZenohSettings, open_session
from tools.cli import SERVICES
from tools.launcher import Supervisor, plan_children
from tools.status import collect, render

EXIT_PIPELINE_INCOMPLETE = 3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover experiment", description=__doc__)
    parser.add_argument("--part", choices=("a", "b"), default="a")
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--policies", default="torque,vision,fusion,force,force+vision")
    parser.add_argument("--robot", default="gen3")
    parser.add_argument("--listen", default="tcp/127.0.0.1:7447")
    parser.add_argument("--out", default=None, help="folder for recordings and the report")
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    out = args.out or tempfile.mkdtemp(prefix="handover-experiment-")
    children, missing = plan_children(args.robot, args.listen, args.listen, record_dir=out)
    supervisor = Supervisor(children, threading.Event())
    print(f"starting {', '.join(c.name for c in children)} on {args.listen}")
    supervisor.start_all()
    try:
        session = open_session(ZenohSettings(connect=[args.listen], connect_timeout_s=20))
        try:
            deadline = time.monotonic() + 20
            expected = {c.name for c in children} - {"router"}
            rows: list[dict] = []
            while time.monotonic() < deadline:
                rows = collect(session, args.robot, timeout_s=1.0)
                if expected <= {r["service"] for r in rows if r.get("alive")}:
                    break
            print(render(rows) if rows else "no service answered")
        finally:
            session.close()
    finally:
        supervisor.stop_all()
    if missing:
        print(
            f"\nThe study (part {args.part}, {args.subjects} subjects, policies {args.policies}) "
            "needs the whole pipeline; not built yet:\n"
            + "\n".join(
                f"  - {name}: {SERVICES[name][1]} (issue {SERVICES[name][2]})" for name in missing
            ),
            file=sys.stderr,
        )
        return EXIT_PIPELINE_INCOMPLETE
    raise RuntimeError("every service is built, but the study runner lands with issue 6")
