"""``paretochair caregiver``: the caregiver's command-line client of a chair over Zenoh,
and (``serve``, ``passwd``) the caregiver web app and its logins.

Thin: argument parsing and printing; the client is :mod:`paretochair.daemon.caregiver`,
the web app :mod:`paretochair.daemon.web` (imported only by ``serve``: it needs aiohttp).
"""

from __future__ import annotations

import argparse
import getpass
import logging
import sys
from collections.abc import Callable
from typing import cast, get_args

from ...policies.schema import validate_document
from ..caregiver import (
    DEFAULT_TIMEOUT,
    EXIT_CODES,
    EXIT_ERROR,
    EXIT_OK,
    EXIT_USAGE,
    CaregiverClient,
    CaregiverError,
    parse_assignments,
    plot_policies,
)
from ..contract import ModeName, PoliciesReply, StatusPayload, valid_name
from ..errors import ConfigError, DaemonError
from ..web.settings import DEFAULT_LISTEN as WEB_LISTEN
from ..web.settings import WebSettings
from ..zenoh_config import DEFAULT_LISTEN, ClientSettings
from . import help_of

#: The modes a ``mode`` request may name.
MODES = get_args(ModeName)
#: Shortest web app password ``caregiver passwd`` accepts.
MIN_PASSWORD = 8

_EPILOG = "exit codes:\n" + "\n".join(f"  {code}  {text}" for code, text in EXIT_CODES.items())


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``caregiver`` sub-command and its actions."""
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group("connection")
    group.add_argument("--chair", required=True, metavar="ID", help="the chair's id")
    group.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"the chair's Zenoh endpoint, repeatable (default: {DEFAULT_LISTEN})",
    )
    group.add_argument(
        "--session-mode",
        choices=("client", "peer"),
        default="client",
        help="zenoh session mode (default: client, which fails at once when refused)",
    )
    group.add_argument("--user", metavar="U", help="your user name (and the key you write)")
    group.add_argument("--password-file", metavar="F", help="file holding your password")
    group.add_argument(
        "--tls-ca", metavar="F", help="PEM of the CA that signed the chair's certificate"
    )
    group.add_argument("--tls-cert", metavar="F", help="your PEM certificate (mutual TLS)")
    group.add_argument("--tls-key", metavar="F", help="your PEM private key (mutual TLS)")
    group.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        metavar="S",
        help=f"seconds to wait for the chair (default: {DEFAULT_TIMEOUT:g})",
    )

    parser = sub.add_parser(
        "caregiver",
        help=help_of("caregiver"),
        description="The caregiver's client of a chair. Every change is confirmed by the "
        "chair's status: a request is done only when the status shows it in force.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    def action(name: str, text: str) -> argparse.ArgumentParser:
        return actions.add_parser(
            name,
            parents=[common],
            help=text,
            description=text,
            epilog=_EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    set_ = action("set", "set the preference (confirmed by the status)")
    set_.add_argument(
        "target", nargs="+", metavar="OBJ=W", help="target in [0, 1] per objective, 1 = best"
    )
    set_.add_argument(
        "--any-set",
        action="store_true",
        help="send no set_id (default: bind the request to the set the chair reports)",
    )
    set_.set_defaults(handler=run_set)

    mode = action("mode", "lower the driving mode (confirmed by the status)")
    mode.add_argument("mode", choices=MODES)
    mode.set_defaults(handler=run_mode)

    status = action("status", "print the chair's status once")
    status.add_argument("--json", action="store_true", help="print the status JSON as received")
    status.set_defaults(handler=run_status)

    watch = action("watch", "follow the chair's status live (Ctrl-C stops)")
    watch.add_argument("--json", action="store_true", help="one status JSON per line")
    watch.add_argument("--count", type=int, metavar="N", help="stop after N statuses")
    watch.set_defaults(handler=run_watch)

    script = action(
        "script",
        "one session, many requests: read `set OBJ=W ...`, `mode M` or `status` lines on "
        "stdin; answer each with one line `ok ...` (status: its JSON) or `error CODE ...`",
    )
    script.set_defaults(handler=run_script)

    policies = action("policies", "print the chair's Pareto front as a table")
    policies.add_argument(
        "--target", nargs="+", metavar="OBJ=W", help="also ask which policy it would pick"
    )
    policies.add_argument("--plot", metavar="FILE", help="draw the front as a PNG")
    policies.add_argument("--x", metavar="NAME", help="objective on the plot's x axis")
    policies.add_argument("--y", metavar="NAME", help="objective on the plot's y axis")
    policies.add_argument("--json", action="store_true", help="print the reply JSON")
    policies.set_defaults(handler=run_policies)

    serve = action(
        "serve",
        "serve the caregiver web app for this chair (its own process; HTTP on loopback "
        "by default, a login even there)",
    )
    serve.add_argument(
        "--listen",
        default=WEB_LISTEN,
        metavar="IP:PORT",
        help=f"where the web app listens (default {WEB_LISTEN}; beyond loopback only with "
        "--https-cert/--https-key)",
    )
    serve.add_argument(
        "--logins",
        required=True,
        metavar="FILE",
        help="the caregivers' logins file (make it with 'paretochair caregiver passwd')",
    )
    serve.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME[:PORT]",
        help="a Host name the caregivers type, besides the listen address (repeatable)",
    )
    serve.add_argument("--https-cert", metavar="F", help="PEM certificate chain for HTTPS")
    serve.add_argument("--https-key", metavar="F", help="the PEM private key of --https-cert")
    serve.set_defaults(handler=run_serve)

    passwd = actions.add_parser(
        "passwd",
        help="set a caregiver's web app password in a logins file (scrypt hash)",
        description="Set (or add) a caregiver's password in the web app's logins file. "
        "The password is read twice from the terminal, or once from standard input with "
        "--stdin; only its scrypt hash is written (file mode 0600).",
    )
    passwd.add_argument("--logins", required=True, metavar="FILE", help="the logins file")
    passwd.add_argument("--user", required=True, metavar="NAME", help="the login name")
    passwd.add_argument(
        "--stdin", action="store_true", help="read the password from standard input"
    )
    passwd.set_defaults(handler=run_passwd)


# --------------------------------------------------------------------------- actions


def run_set(args: argparse.Namespace) -> int:
    """``caregiver set``."""

    def act(client: CaregiverClient) -> int:
        target = parse_assignments(args.target)
        done = client.set_preference(
            target, timeout=args.timeout, bind_to_loaded_set=not args.any_set
        )
        print(done.message)
        return EXIT_OK

    return _with_client(args, act)


def run_mode(args: argparse.Namespace) -> int:
    """``caregiver mode``."""

    def act(client: CaregiverClient) -> int:
        print(client.set_mode(args.mode, timeout=args.timeout).message)
        return EXIT_OK

    return _with_client(args, act)


def run_status(args: argparse.Namespace) -> int:
    """``caregiver status``."""

    def act(client: CaregiverClient) -> int:
        status = client.status(args.timeout)
        print(status.model_dump_json() if args.json else format_status(status))
        return EXIT_OK

    return _with_client(args, act)


def run_watch(args: argparse.Namespace) -> int:
    """``caregiver watch``."""

    def act(client: CaregiverClient) -> int:
        for n, status in enumerate(client.watch(args.timeout), start=1):
            print(status.model_dump_json() if args.json else format_status_line(status), flush=True)
            if args.count is not None and n >= args.count:
                break
        return EXIT_OK

    return _with_client(args, act)


def script_line(client: CaregiverClient, line: str, timeout: float) -> str:
    """Carry out one ``caregiver script`` line; its answer (never raises a client error)."""
    words = line.split()
    try:
        if words[:1] == ["set"] and len(words) > 1:
            done = client.set_preference(parse_assignments(words[1:]), timeout=timeout)
            return f"ok {done.message}"
        if words[:1] == ["mode"] and len(words) == 2 and words[1] in MODES:
            mode = cast(ModeName, words[1])
            return f"ok {client.set_mode(mode, timeout=timeout).message}"
        if words == ["status"]:
            return f"ok {client.status(timeout).model_dump_json()}"
    except CaregiverError as err:
        return f"error {err.exit_code} {err}"
    return f"error {EXIT_USAGE} {line.strip()!r}: not `set OBJ=W ...`, `mode M` or `status`"


def run_script(args: argparse.Namespace) -> int:
    """``caregiver script``: one Zenoh session for every line of stdin, until it ends."""

    def act(client: CaregiverClient) -> int:
        print("ok ready", flush=True)
        for line in sys.stdin:
            print(script_line(client, line, args.timeout), flush=True)
        return EXIT_OK

    return _with_client(args, act)


def run_policies(args: argparse.Namespace) -> int:
    """``caregiver policies``."""

    def act(client: CaregiverClient) -> int:
        target = parse_assignments(args.target) if args.target else None
        reply = client.policies(target, timeout=args.timeout)
        print(reply.model_dump_json() if args.json else format_policies(reply, args.chair))
        if args.plot:
            plot_policies(reply, args.plot, x=args.x, y=args.y)
            print(f"wrote {args.plot}", file=sys.stderr)
        return EXIT_OK

    return _with_client(args, act)


def run_serve(args: argparse.Namespace) -> int:
    """``caregiver serve``: the web app, until SIGINT or SIGTERM."""
    import asyncio  # noqa: PLC0415

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        from ..web.app import serve  # noqa: PLC0415  (aiohttp: only for this action)
    except ImportError as err:
        print(
            f"paretochair caregiver serve: needs the web extra ({err.name} is missing): "
            "pip install 'paretochair[web]'",
            file=sys.stderr,
        )
        return EXIT_ERROR
    document: dict[str, object] = {
        "listen": args.listen,
        "logins": args.logins,
        "allowed_hosts": args.allowed_host,
        "apply_timeout": args.timeout,
    }
    if args.https_cert:
        document["https_cert"] = args.https_cert
    if args.https_key:
        document["https_key"] = args.https_key
    try:
        client = _settings(args)
        web = validate_document(WebSettings, document, "options", ConfigError)
        CaregiverClient(client, args.chair)  # checks the chair id and the user name
    except (ConfigError, CaregiverError) as err:
        print(f"paretochair caregiver serve: {err}", file=sys.stderr)
        return EXIT_USAGE

    def announce(line: str) -> None:
        print(line, flush=True)

    try:
        return asyncio.run(
            serve(web, client, args.chair, args.user or "caregiver", announce=announce)
        )
    except DaemonError as err:
        print(f"paretochair caregiver serve: {err}", file=sys.stderr)
        return EXIT_ERROR


def run_passwd(args: argparse.Namespace) -> int:
    """``caregiver passwd``: set a password in the web app's logins file."""
    from ..web.passwords import set_password  # noqa: PLC0415

    if not valid_name(args.user):
        print(f"paretochair caregiver passwd: {args.user!r} is not a valid name", file=sys.stderr)
        return EXIT_USAGE
    if args.stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        password = getpass.getpass(f"new password for {args.user}: ")
        if getpass.getpass("again: ") != password:
            print("paretochair caregiver passwd: the two passwords differ", file=sys.stderr)
            return EXIT_USAGE
    if len(password) < MIN_PASSWORD:
        print(
            f"paretochair caregiver passwd: a password needs at least {MIN_PASSWORD} characters",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        set_password(args.logins, args.user, password)
    except ConfigError as err:
        print(f"paretochair caregiver passwd: {err}", file=sys.stderr)
        return EXIT_ERROR
    print(f"{args.logins}: password of {args.user} set", file=sys.stderr)
    return EXIT_OK


def _with_client(args: argparse.Namespace, act: Callable[[CaregiverClient], int]) -> int:
    try:
        settings = _settings(args)
    except ConfigError as err:
        print(f"paretochair caregiver {args.action}: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        with CaregiverClient(settings, args.chair) as client:
            return act(client)
    except CaregiverError as err:
        print(f"paretochair caregiver {args.action}: {err}", file=sys.stderr)
        return err.exit_code


def _settings(args: argparse.Namespace) -> ClientSettings:
    document: dict[str, object] = {
        "connect": args.connect or [DEFAULT_LISTEN],
        "mode": args.session_mode,
        "connect_timeout": args.timeout,
    }
    if args.user:
        document["user"] = args.user
    if args.password_file:
        document["password_file"] = args.password_file
    if args.tls_ca or args.tls_cert or args.tls_key:
        tls: dict[str, object] = {"mtls": bool(args.tls_cert)}
        if args.tls_ca:
            tls["root_ca_certificate"] = args.tls_ca
        if args.tls_cert:
            tls["certificate"] = args.tls_cert
        if args.tls_key:
            tls["private_key"] = args.tls_key
        document["tls"] = tls
    return validate_document(ClientSettings, document, "options", ConfigError)


# --------------------------------------------------------------------------- printing


def format_status(status: StatusPayload) -> str:
    """A multi-line summary of a status for people."""
    last = status.last_request
    request = "-"
    if last is not None:
        verdict = "accepted" if last.accepted else f"refused: {last.reason}"
        request = f"{last.kind} {last.request_id} from {last.user}, {verdict}"
    rejected = (
        "-"
        if status.last_rejected is None
        else (f"{status.last_rejected.key}: {status.last_rejected.reason}")
    )
    battery = status.battery
    lines = [
        f"chair        {status.chair_id} (boot {status.boot_id[:8]}, seq {status.seq}, "
        f"t {status.time:.2f} s)",
        f"set          {status.set_id or 'none (manual only)'}",
        f"mode         {status.mode}",
        f"policy       {_dash(status.policy)}",
        f"target       {_target(status.target)}",
        f"command      v {status.v:.3f} m/s, omega {status.omega:.3f} rad/s",
        f"stop         {_dash(status.stop_reason)}"
        + (f" (all: {', '.join(status.stop_reasons)})" if status.stop_reasons else ""),
        f"limited by   {_dash(status.limited_by)}",
        f"faults       {', '.join(status.faults) or '-'}",
        f"battery      {_dash(battery.percent)} %"
        + (" charging" if battery.charging else "")
        + (" low" if battery.low else "")
        + ("" if battery.fresh else " (stale)"),
        f"last request {request}",
        f"rejected     {status.rejected} (last: {rejected}), shed {status.shed}",
        f"ticks        {status.ticks}, deadline misses {status.deadline_misses}",
    ]
    return "\n".join(lines)


def format_status_line(status: StatusPayload) -> str:
    """One line per status for ``watch``."""
    last = status.last_request
    request = "-"
    if last is not None:
        request = f"{last.user}/{last.request_id} {'ok' if last.accepted else 'refused'}"
    return (
        f"seq {status.seq:>6}  t {status.time:9.2f}  {status.mode:<10}  policy "
        f"{_dash(status.policy):>3}  v {status.v:+.2f}  omega {status.omega:+.2f}  stop "
        f"{_dash(status.stop_reason)}  limited {_dash(status.limited_by)}  faults "
        f"{','.join(status.faults) or '-'}  rejected {status.rejected}  shed {status.shed}  "
        f"last {request}"
    )


def format_policies(reply: PoliciesReply, chair: str) -> str:
    """The front as a table: raw values, normalised values (1 = best), selectable."""
    names = [o.name for o in reply.objectives]
    raw_heads = [f"{o.name} [{o.unit}]" if o.unit else o.name for o in reply.objectives]
    norm_heads = [f"{n}*" for n in names]
    header = ["#", "selectable", *raw_heads, *norm_heads, "note"]
    rows = []
    for p in reply.policies:
        norm = p.normalised or {}
        note = p.reason or ""
        if reply.selected == p.index:
            note = ("<- would be picked " + note).strip()
        rows.append(
            [
                str(p.index),
                "yes" if p.selectable else "no",
                *(f"{p.values[n]:.6g}" for n in names),
                *(f"{norm[n]:.3f}" if n in norm else "-" for n in names),
                note,
            ]
        )
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    senses = ", ".join(f"{o.name} ({o.sense})" for o in reply.objectives)
    out = [
        f"chair {chair}: set {reply.set_id[:12]}, selector {reply.selector}, "
        f"{len(reply.policies)} policies; objectives {senses}; * = normalised, 1 = best",
        "  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)).rstrip(),
    ]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    if reply.selected is not None:
        out.append(f"for that target the chair would pick policy {reply.selected}")
    return "\n".join(out)


def _dash(value: object) -> str:
    return "-" if value is None else str(value)


def _target(target: dict[str, float] | None) -> str:
    if target is None:
        return "-"
    return ", ".join(f"{k}={v:g}" for k, v in target.items())
