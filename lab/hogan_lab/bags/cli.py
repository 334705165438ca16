"""hogan-record: the command line of the recorder (record, or --recover a killed bag)."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Sequence

import yaml

from hogan_lab.bags.format import NODE_PARAM_CHANGES_SECTION, NODE_PARAMS_SECTION, BagError
from hogan_lab.bags.metadata import config_strings, default_bag_name
from hogan_lab.bags.qos import DEFAULT_QOS_DEPTH
from hogan_lab.bags.recorder import FLUSH_PERIOD_S, TopicSelection, record
from hogan_lab.bags.recovery import recover_bag
from hogan_lab.base.rosenv import ensure_local_discovery


def load_config_args(json_files: Sequence[str] = (), pairs: Sequence[str] = ()) -> dict[str, Any]:
    """Merge ``--config-json [SECTION=]FILE`` and ``--config KEY=VALUE`` into {section: value}.

    FILE is JSON or YAML; without SECTION= it must be a mapping of sections. KEY may be
    dotted (``impedance.K``) to set a nested key; VALUE is parsed as JSON, else kept a string.
    """
    config: dict[str, Any] = {}
    for spec in json_files:
        section, sep, fname = spec.partition("=")
        if not sep:
            section, fname = "", spec
        path = Path(fname)
        if not path.is_file():
            raise ValueError(f"--config-json {spec!r}: file {fname!r} not found")
        try:
            value = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise ValueError(f"--config-json {spec!r}: not JSON/YAML: {exc}") from None
        if section:
            config[section] = value
        elif isinstance(value, dict):
            config.update({str(k): v for k, v in value.items()})
        else:
            raise ValueError(f"--config-json {spec!r}: without SECTION= the file must hold a mapping")
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--config {pair!r}: expected KEY=VALUE")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        *parents, leaf = key.split(".")
        node = config
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--config {pair!r}: {p!r} already holds a non-mapping value")
        node[leaf] = value
    config_strings(config)  # fail now, not at the end of a run
    return config


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="hogan-record",
        description="Record ROS 2 topics into a rosbag2 folder (mcap), with the run configuration inside.",
    )
    p.add_argument("-o", "--out", help="bag folder to create (default bags/rosbag2_<date-time>); never overwritten")
    p.add_argument("--topics", nargs="+", default=[], metavar="T", help="topics to record")
    p.add_argument("--regex", "-e", help="also record topics matching this regular expression (re.search)")
    p.add_argument("--all", "-a", action="store_true", help="record every topic")
    p.add_argument("--config-json", action="append", default=[], metavar="[SECTION=]FILE",
                   help="a JSON/YAML file stored in the bag as SECTION (or a mapping of sections)")
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="one config value (dotted KEY, VALUE parsed as JSON if it is)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    p.add_argument("--use-sim-time", action="store_true", help="log_time from /clock instead of system time")
    p.add_argument("--ready-file", help="written (JSON) once the listed topics are subscribed and matched")
    p.add_argument("--wait-topics", default="", metavar="T1,T2",
                   help="comma-separated topics that must be matched before the ready file appears")
    p.add_argument("--qos-depth", type=int, default=DEFAULT_QOS_DEPTH,
                   help="queue depth (messages) for best-effort topics; reliable ones are KEEP_ALL")
    p.add_argument("--flush-period", type=float, default=FLUSH_PERIOD_S,
                   help="flush a chunk to disk every S seconds")
    p.add_argument("--node-params", action=argparse.BooleanOptionalAction, default=None,
                   help="store every node's parameters (asked once per node) in the bag's configuration, "
                        f"section {NODE_PARAMS_SECTION!r}, and every later change with its time in "
                        f"{NODE_PARAM_CHANGES_SECTION!r} (/parameter_events recorded too; default: on with --all)")
    p.add_argument("--recover", metavar="BAG", help="rebuild a finished bag from one whose recorder was killed")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point (hogan-record). Exit 0 on a finished bag, 2 on bad input."""
    args = _parse_args(argv)
    if args.recover:
        try:
            rep = recover_bag(args.recover)
        except BagError as exc:
            print(f"hogan-record: {exc}", file=sys.stderr)
            return 2
        if rep.complete and rep.original is None:
            print(f"{rep.path}: already complete, nothing to recover")
        else:
            print(f"recovered {rep.path}: {sum(rep.counts.values())} messages "
                  f"(stopped at: {rep.stop_reason or 'end of file'}); original kept as {rep.original}")
        for t, n in sorted(rep.counts.items()):
            print(f"  {t}  {n}")
        return 0
    wait = [t for t in args.wait_topics.split(",") if t]
    try:
        selection = TopicSelection(tuple(args.topics), args.regex, args.all)
        config = load_config_args(args.config_json, args.config)
        output = Path(args.out) if args.out else Path("bags") / default_bag_name()
        if output.exists():
            raise BagError(f"bag folder {str(output)!r} already exists; refusing to overwrite it")
    except (ValueError, TypeError, BagError) as exc:
        print(f"hogan-record: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()  # the loop finishes the file; a second signal changes nothing

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # Our own handlers: rclpy's would shut the context down before the bag is finished.

    ensure_local_discovery()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        summary = record(
            output, selection, config, args.duration, args.use_sim_time, args.ready_file, wait, stop,
            qos_depth=args.qos_depth, flush_period_s=args.flush_period,
            node_params=args.all if args.node_params is None else args.node_params,
        )
    except (ValueError, BagError) as exc:
        print(f"hogan-record: {exc}", file=sys.stderr)
        return 2
    finally:
        rclpy.try_shutdown()
    print(summary.table(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
