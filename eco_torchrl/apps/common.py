"""What every tool shares: the run dir, the one mapping from an error to ``error: <key>: <why>`` and
exit code 2, the checked and typed config, and the command-line overrides. No torchrl here: a tool's
``--help`` and its config errors come before the RL stack is imported."""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import functools
import re
import sys
import time
from pathlib import Path

from hydra._internal.utils import get_args_parser  # Hydra's own parser of its command line
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import IntervalSweep
from hydra.errors import HydraException, MissingConfigException
from omegaconf import OmegaConf, open_dict
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

from ..params import EcoError, override_key
from .config import CONF_DIR, compose, load, no_such_key

EXIT_BAD_INPUT = 2  # a bad config value, data file, checkpoint, or a missing optional tool
EXIT_INTERRUPTED = 130  # SIGINT / SIGTERM: what was done is saved (each tool says where)


class Abort(SystemExit):
    """The one way a tool ends on bad input: ``error: <message>`` on stderr, exit code 2."""

    def __init__(self, message: str):
        print(f"error: {message}", file=sys.stderr)
        super().__init__(EXIT_BAD_INPUT)


def fail(msg: str) -> None:
    raise Abort(msg)


_OC_TYPES = {"Float": "a number", "Integer": "an integer", "Boolean": "true or false", "String": "a string"}


def _hydra_error_line(e: Exception) -> str:
    """``<key>: <why>`` of a Hydra / OmegaConf composition error: an unknown key or option (with the
    nearest valid name), a wrong type (naming the key and the type), a bad override."""
    chain = [e]
    while chain[-1].__cause__ is not None:
        chain.append(chain[-1].__cause__)
    missing = next((x for x in chain if isinstance(x, MissingConfigException)), None)
    if missing is not None and missing.missing_cfg_file:
        group, _, name = missing.missing_cfg_file.rpartition("/")
        options = missing.options or []
        if not options:
            return f"{group or 'config'}: no config {name!r} in {CONF_DIR}"
        near = difflib.get_close_matches(name, options, n=1)
        plugin = " (a Hydra plugin: pip install -e '.[sweeps]', or '.[ray]')" if group.startswith("hydra/") else ""
        return (
            f"{group}: no option {name!r}{f' (did you mean {near[0]}?)' if near else ''} (choose {', '.join(options)})"
            + plugin
        )
    keyed = next((x for x in chain if getattr(x, "full_key", None)), None)
    if keyed is None:
        first = str(e).strip().splitlines()[0]
        group = re.match(r"Could not override '(.+?)'\. No match in the defaults list", first)
        return f"{group[1]}: not a config group of this tool" if group else f"overrides: {first}"
    key, msg = keyed.full_key, str(keyed.msg or keyed).strip().splitlines()[0]
    if isinstance(keyed, (ConfigKeyError, ConfigAttributeError)):
        cls = getattr(keyed, "object_type", None)
        return f"{key}: {no_such_key(key, [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else [])}"
    typed_as = re.match(r"Value '(.*)' of type '\w+' could not be converted to (\w+)", msg)
    if typed_as:
        return f"{key}: must be {_OC_TYPES.get(typed_as[2], typed_as[2])}, got {typed_as[1]!r}"
    if "is not a ListConfig" in msg or "is not a DictConfig" in msg:
        return f"{key}: must be a {'list' if 'ListConfig' in msg else 'mapping'}, got {keyed.value!r}"
    return f"{key}: {msg}"


@contextlib.contextmanager
def reported(key: str | None = None):
    """Inside it, an error of the library (``params.EcoError``: bad config, data, checkpoint, missing
    tool) or of Hydra's composition ends the tool with ``error: [<key>: ]<why>`` and exit code 2."""
    try:
        yield
    except EcoError as e:
        fail(f"{key}: {e}" if key else str(e))
    except (HydraException, OmegaConfBaseException) as e:
        fail(_hydra_error_line(e))


def tool(main):
    """A ``python -m eco_torchrl.<tool>`` entry ``main(argv) -> exit code``: an error of the library or
    of the config inside it returns 2 after its one line (``error: <key>: <why>``), never a traceback."""

    @functools.wraps(main)
    def run(argv=None) -> int:
        try:
            with reported():
                return main(argv)
        except Abort as e:
            return e.code

    return run


def typed(cfg, schema: type | None = None):
    """The config validated as a whole and converted to its dataclasses (``config.load``): the one
    conversion, below the apps nothing reads a DictConfig; a bad value ends the app with its one line
    ``error: <key>: <why>`` (exit 2)."""
    with reported():
        return load(cfg, schema)


def checked(cfg):
    """``cfg`` itself, once it is valid (``typed``): for an app that keeps the DictConfig (to save it)."""
    typed(cfg)
    return cfg


def subcommand(argv: list[str], doc: str, choices, what: str = "command"):
    """A tool's first argument: ``(command, the rest)``, or the exit code where there is none to run:
    0 after printing ``doc`` for ``-h``/``--help``, 2 after printing it (and, for an unknown one,
    ``error: unknown <what> ...`` on stderr) otherwise."""
    if argv[:1] in (["-h"], ["--help"]):
        print(doc)
        return 0
    if not argv or argv[0] not in choices:
        print(doc)
        if argv:
            print(
                f"error: unknown {what} {argv[0]!r} (choose {', '.join(choices)}; --help: the usage)", file=sys.stderr
            )
        return 2
    return argv[0], argv[1:]


def every_kth(es, split: str, k: int):
    """(events 0, k, 2k, ... of ``es``, their label): the ``every=k`` sample of an evaluated split, named
    ``<split>[::k]`` (k = 1: ``es`` and ``split`` themselves)."""
    if k == 1:
        return es, split
    return es.subset(list(range(0, len(es), k))), f"{split}[::{k}]"


def run_dir() -> Path:
    """The run dir of a Hydra app (``hydra.run.dir``)."""
    return Path(HydraConfig.get().runtime.output_dir)


def sweep_identity(hc=None) -> dict:
    """What names a run among its sweep's (Hydra's config of the job, ``hc``; default: this app's): in a
    multirun, ``group`` "<config name>@<sweep dir>", ``label`` its overrides as Hydra names its job
    (``hydra.job.override_dirname``) and ``overrides`` the job's own; outside one, nothing."""
    if hc is None:
        if not HydraConfig.initialized():
            return {}
        hc = HydraConfig.get()
    if not str(getattr(hc.mode, "name", hc.mode)).endswith("MULTIRUN"):
        return {}
    return {
        "group": f"{hc.job.config_name}@{hc.sweep.dir}",
        "label": str(hc.job.override_dirname),
        "overrides": [str(o) for o in hc.overrides.task],
    }


def cli_overrides() -> list[str]:
    """The overrides the user gave on the command line (none outside a Hydra app)."""
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def compose_tool(tool: str, argv: list[str], config_name: str | None = None):
    """(composed config, run dir) of a ``python -m eco_torchrl.<tool>`` command that composes its config
    outside ``@hydra.main``. The run dir is taken as every tool takes it, ``hydra.run.dir=<dir>``
    (default ``outputs/<tool>/<time>``); any other ``hydra.*`` override means nothing to such a tool and
    is an error, never ignored."""
    hydra_args = [a for a in argv if override_key(a).startswith("hydra.")]
    rest = [a for a in argv if a not in hydra_args]
    out = None
    for a in hydra_args:
        if override_key(a) != "hydra.run.dir" or "=" not in a:
            fail(f"{override_key(a)}: not used by python -m eco_torchrl.{tool} (it takes hydra.run.dir=<dir> only)")
        out = Path(a.split("=", 1)[1])
    with reported():
        cfg = compose(config_name or tool, rest)
    # its values: each caller's typed(), the one validation
    return cfg, out or Path("outputs") / tool / time.strftime("%Y-%m-%d_%H-%M-%S")


def _sweep_values(overrides: list[str]) -> list[list[str]]:
    """The override lists a multirun's jobs take, as far as their validity goes: every sweep at its first
    value, then each value of each sweep in turn (a choice's values, a range's, an interval's two ends)."""
    parsed = OverridesParser.create().parse_overrides(overrides)
    options = []
    for o in parsed:
        if not o.is_sweep_override():
            options.append([o.input_line])
            continue
        sweep = o.value()
        inner = getattr(sweep, "sweep", None) if not isinstance(sweep, IntervalSweep) else None
        sweep = inner if isinstance(inner, IntervalSweep) else sweep  # tag(log, interval(...))
        if isinstance(sweep, IntervalSweep):
            values = [str(sweep.start), str(sweep.end)] if isinstance(sweep.start, float) else [str(sweep.start)]
        else:
            values = list(o.sweep_string_iterator())
        options.append([f"{o.get_key_element()}={v}" for v in values])
    first = [opts[0] for opts in options]
    jobs = [first]
    for i, opts in enumerate(options):
        jobs += [first[:i] + [v] + first[i + 1 :] for v in opts[1:]]
    return jobs


def precheck(config_name: str, argv: list[str] | None = None) -> None:
    """The config a Hydra app's command line composes, validated before Hydra runs (so before it makes a
    run directory; ``--cfg job`` included): a bad key, option, type or value ends the app with its one line
    ``error: <key>: <why>``, exit code 2. A multirun's sweeps (on the command line or in the config's
    ``hydra.sweeper.params``) are validated value by value. Hydra's own flags (``--help``, ``--info``,
    ``--shell-completion``) pass through untouched."""
    args, _ = get_args_parser().parse_known_args(sys.argv[1:] if argv is None else argv)
    if args.help:
        from .reference import text  # lazy: only --help reads the fields' comments

        me = Path(sys.argv[0])
        prog = f"python -m eco_torchrl.{me.stem}" if me.parent.name == "eco_torchrl" else f"python {me.name}"
        print(f"usage: {prog} [-m] [--cfg job] [--config-dir DIR --config-name NAME] [key=value ...]")
        print("(Hydra's own flags: --hydra-help; every key: docs/reference/config.md)\n")
        print(text(config_name))
        sys.exit(0)
    if args.hydra_help or args.info or args.shell_completion or args.config_path:
        return  # Hydra's own flags; a config path of the user's own (Hydra composes and checks it)
    name = args.config_name or config_name
    overrides = [o for o in args.overrides if not override_key(o).startswith("hydra")]
    try:
        with reported():
            jobs = [overrides]
            if args.multirun:
                hc = compose(name, _sweep_values(overrides)[0], hydra=True, config_dir=args.config_dir)
                params = OmegaConf.select(hc, "hydra.sweeper.params", default=None) or {}
                given = {override_key(o) for o in overrides}
                jobs = _sweep_values([f"{k}={v}" for k, v in params.items() if k not in given] + overrides)
            for job in jobs:
                cfg = compose(name, job, hydra=True, config_dir=args.config_dir)
                HydraConfig.instance().set_config(cfg)  # for ${hydra:...} interpolations, as in the app
                with open_dict(cfg):
                    del cfg["hydra"]
                load(cfg)
    except Abort as e:
        sys.exit(e.code)
