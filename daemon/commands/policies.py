"""``paretochair policies``: inspect, choose from, draw and merge Pareto set files.

Thin: parsing and printing only; the file format, the selector, the plot and the merge
live in :mod:`paretochair.policies`.
"""

from __future__ import annotations

import argparse
from importlib import metadata

from ...policies.evolve.history import read_history
from ...policies.merge import NamedSet, merge_sets
from ...policies.paretoset import ParetoSet
from ...policies.plot import informative_objectives
from ...policies.rnn import RNNSpec
from ...policies.selector import SELECTORS, get_selector, parse_preference
from ...policies.setfile import SetFile, load_key, load_set_file, write_set
from ..errors import ConfigError
from . import help_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``policies`` sub-command and its actions."""
    parser = sub.add_parser("policies", help=help_of("policies"))
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    show = actions.add_parser("show", help="print a set's header and a table of its policies")
    _file_args(show)
    show.add_argument(
        "--sort",
        metavar="NAME",
        help="order the table by this objective, best first, or 'index' for the file's "
        "order (default: the plot's x axis, the first objective that varies over the "
        "feasible policies and is no constraint)",
    )
    show.set_defaults(handler=run_show)

    select = actions.add_parser("select", help="pick the policy matching a preference")
    _file_args(select)
    _pref_arg(select, required=True)
    select.add_argument(
        "--rule",
        default="nearest",
        choices=sorted(SELECTORS),
        help="nearest: paper §4.4 (Euclidean); asf: achievement scalarising (default: nearest)",
    )
    select.set_defaults(handler=run_select)

    plot = actions.add_parser(
        "plot", help="draw the front (FILE) or an evolution history (--history) as a PNG"
    )
    plot.add_argument("file", nargs="?", metavar="FILE", help="Pareto set file")
    plot.add_argument("--key", metavar="KEYFILE", help="verify the file's signature with this key")
    plot.add_argument(
        "--history", metavar="HISTORY", help="draw this evolution history instead of a set"
    )
    plot.add_argument("-o", "--output", required=True, metavar="OUT.png", help="PNG to write")
    plot.add_argument(
        "--x",
        metavar="NAME",
        help="objective on the x axis (default: the first that varies over the feasible "
        "policies and is no constraint)",
    )
    plot.add_argument(
        "--y", metavar="NAME", help="objective on the y axis (default: the next such one)"
    )
    plot.add_argument(
        "--size",
        metavar="NAME",
        help="objective drawn as marker size (default: the next one that varies; '' for none)",
    )
    _pref_arg(plot, required=False)
    plot.set_defaults(handler=run_plot)

    merge = actions.add_parser(
        "merge", help="merge sets of one problem, keeping the constrained non-dominated policies"
    )
    merge.add_argument("files", nargs="+", metavar="FILE", help="Pareto set files to merge")
    merge.add_argument("-o", "--output", required=True, metavar="OUT", help="file to write")
    merge.add_argument(
        "--key",
        metavar="KEYFILE",
        help="inputs must be signed with this key, and the output is signed with it",
    )
    merge.set_defaults(handler=run_merge)


def _file_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="Pareto set file")
    parser.add_argument(
        "--key", metavar="KEYFILE", help="verify the file's signature with this key"
    )


def _pref_arg(parser: argparse.ArgumentParser, *, required: bool) -> None:
    parser.add_argument(
        "--pref",
        action="append",
        required=required,
        default=None,
        metavar="NAME=W",
        help="target in [0, 1] for an objective (1 = best); repeat for several",
    )


def _load(args: argparse.Namespace) -> SetFile:
    key = load_key(args.key) if args.key else None
    return load_set_file(args.file, key)


def run_show(args: argparse.Namespace) -> int:
    """Print the header (kind, period, limits, provenance, signature) and the table."""
    loaded = _load(args)
    for line in header_lines(loaded):
        print(line)
    print()
    for line in table_lines(loaded.pset, sort=args.sort):
        print(line)
    return 0


def run_select(args: argparse.Namespace) -> int:
    """Print the chosen policy's index, score and objective values."""
    pset = _load(args).pset
    selection = get_selector(args.rule).select(pset, parse_preference(args.pref))
    i = selection.index
    score = "distance" if selection.rule == "nearest" else "achievement"
    print(f"policy {i} (rule {selection.rule}, {score} {selection.score:.6g})")
    for k, objective in enumerate(pset.objectives):
        value = _value(pset.values[i, k], pset.spread[i, k], objective.unit)
        print(f"  {objective.name}: {value}  (normalised {selection.normalised[k]:.4f})")
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """Draw the front, or an evolution history, to a PNG."""
    from ...policies.plot import plot_front, plot_history  # noqa: PLC0415 (keeps matplotlib out of the CLI start)

    if (args.file is None) == (args.history is None):
        raise ConfigError("policies plot: give either a set FILE or --history HISTORY")
    if args.history is not None:
        if args.x or args.y or args.size or args.pref or args.key:
            raise ConfigError("policies plot --history takes no --x/--y/--size/--pref/--key")
        plot_history(read_history(args.history), args.output)
        print(f"wrote {args.output}")
        return 0
    pset = _load(args).pset
    preference = parse_preference(args.pref) if args.pref else None
    plot_front(pset, args.output, x=args.x, y=args.y, size=args.size, preference=preference)
    print(f"wrote {args.output}")
    return 0


def run_merge(args: argparse.Namespace) -> int:
    """Merge the files and write the result atomically."""
    key = load_key(args.key) if args.key else None
    inputs = [NamedSet(path, load_set_file(path, key).pset) for path in args.files]
    merged = merge_sets(inputs, code_version=_version())
    write_set(args.output, merged, key)
    total = sum(len(s.pset) for s in inputs)
    print(f"merged {len(inputs)} sets ({total} policies) into {len(merged)}: {args.output}")
    return 0


def header_lines(loaded: SetFile) -> list[str]:
    """The ``show`` header: what the set is and where it came from."""
    pset, prov = loaded.pset, loaded.pset.provenance
    if loaded.key_id is None:
        signature = "unsigned"
    elif loaded.verified:
        signature = f"signed by key {loaded.key_id}, verified"
    else:
        signature = f"signed by key {loaded.key_id}, NOT verified (no --key given)"
    lines = [
        f"Pareto set {loaded.source}",
        f"  format     version {loaded.version}, sha256 {loaded.sha256[:16]}…, {signature}",
        f"  policies   {len(pset)} ({int(pset.feasible.sum())} feasible)",
        *_describe(pset),
    ]
    period = "none" if pset.control_period is None else f"{pset.control_period:g} s"
    lines.append(f"  period     {period}")
    if pset.limits is not None:
        lim = pset.limits
        lines.append(
            f"  limits     v_max {lim.v_max:g} m/s, omega_max {lim.omega_max:.4g} rad/s, "
            f"accel_max {lim.accel_max:g} m/s², alpha_max {lim.alpha_max:g} rad/s²"
        )
    else:
        lines.append("  limits     none")
    seed = "none" if prov.seed is None else str(prov.seed)
    lines.append(
        f"  provenance problem {prov.problem}, seed {seed}, {prov.evaluations} evaluations, "
        f"code {prov.code_version or '?'}, created {prov.created or '?'}"
    )
    if prov.world_sha256:
        lines.append(f"             world sha256 {prov.world_sha256}")
    for objective in pset.objectives:
        unit = f" [{objective.unit}]" if objective.unit else ""
        text = f": {objective.description}" if objective.description else ""
        lines.append(f"  objective  {objective.name} ({objective.sense}){unit}{text}")
    for constraint in pset.constraints:
        text = f": {constraint.description}" if constraint.description else ""
        lines.append(f"  constraint {constraint.name}{text}")
    return lines


def table_lines(pset: ParetoSet, sort: str | None = None) -> list[str]:
    """One row per policy: index, every objective as ``mean ± std unit``, constraints.

    Rows are ordered by the objective ``sort``, best first (ties by index), by default
    the first of :func:`~paretochair.policies.plot.informative_objectives`, so that the
    table reads along the front; ``"index"`` keeps the file's order.

    Raises:
        ConfigError: ``sort`` is neither ``index`` nor an objective of the set.
    """
    header = ["#", *pset.objective_names, "constraints"]
    rows = []
    for i in _row_order(pset, sort):
        cells = [str(i)]
        cells += [
            _value(pset.values[i, k], pset.spread[i, k], o.unit)
            for k, o in enumerate(pset.objectives)
        ]
        broken = [
            f"{c.name}={pset.violations[i, j]:.4g}"
            for j, c in enumerate(pset.constraints)
            if pset.violations[i, j] > 0
        ]
        cells.append("VIOLATED " + ", ".join(broken) if broken else "ok")
        rows.append(cells)
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]
    lines = [
        "  ".join(
            h.rjust(w) if c == 0 else h.ljust(w) for c, (h, w) in _cols(header, widths)
        ).rstrip()
    ]
    lines.append("  ".join("-" * w for w in widths))
    lines += [
        "  ".join(x.rjust(w) if c == 0 else x.ljust(w) for c, (x, w) in _cols(r, widths)).rstrip()
        for r in rows
    ]
    return lines


def _row_order(pset: ParetoSet, sort: str | None) -> list[int]:
    if sort == "index":
        return list(range(len(pset)))
    names = pset.objective_names
    if sort is not None and sort not in names:
        raise ConfigError(
            f"--sort: no objective named {sort!r}; this set has: {', '.join(names)} (or index)"
        )
    k = informative_objectives(pset)[0] if sort is None else names.index(sort)
    keyed = pset.values[:, k] * pset.objectives[k].sign  # ascending: best first
    return sorted(range(len(pset)), key=lambda i: (float(keyed[i]), i))


def _cols(cells: list[str], widths: list[int]) -> enumerate[tuple[str, int]]:
    return enumerate(zip(cells, widths, strict=True))


def _value(mean: float, std: float, unit: str) -> str:
    return f"{mean:.4g} ± {std:.2g} {unit}".rstrip()


def _describe(pset: ParetoSet) -> list[str]:
    spec = pset.spec
    if isinstance(spec, RNNSpec):
        ins = ", ".join(f"{s.name} (full scale {s.full_scale:g} {s.unit})" for s in spec.inputs)
        outs = ", ".join(f"{o.name} [{o.low:.4g}, {o.high:.4g}] {o.unit}" for o in spec.outputs)
        return [
            f"  kind       rnn: {spec.n_hidden} hidden units, {spec.n_params} parameters, "
            f"weights within ±{spec.weight_bound:g}",
            f"  inputs     {ins}",
            f"  outputs    {outs}",
        ]
    return [
        f"  kind       fsc: {spec.n_nodes} nodes, {spec.n_params} parameters, "
        f"logits within ±{spec.logit_bound:g}",
        f"  actions    {', '.join(spec.actions)}",
        f"  observe    {', '.join(spec.observations)}",
    ]


def _version() -> str:
    try:
        return metadata.version("paretochair")
    except metadata.PackageNotFoundError:
        return ""
