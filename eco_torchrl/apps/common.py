"""What every tool shares: the run dir, the one mapping from an error to ``error: <key>: <why>`` and
exit code 2, the checked and typed config, and the command-line overrides. No torchrl here: a tool's
``--help`` and its config errors come before the RL stack is imported."""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..params import EcoError, override_key
from .config import compose, validate

EXIT_BAD_INPUT = 2  # a bad config value, data file, checkpoint, or a missing optional tool
EXIT_INTERRUPTED = 130  # SIGINT / SIGTERM: what was done is saved (each tool says where)


class Abort(SystemExit):
    """The one way a tool ends on bad input: ``error: <message>`` on stderr, exit code 2."""

    def __init__(self, message: str):
        print(f"error: {message}", file=sys.stderr)
        super().__init__(EXIT_BAD_INPUT)


def fail(msg: str) -> None:
    raise Abort(msg)


def _hydra_error_line(e: Exception) -> str:
    """``<key>: <why>`` of a Hydra / OmegaConf composition error (an unknown key, a wrong type)."""
    cause = e
    while cause.__cause__ is not None and not getattr(cause, "full_key", None):
        cause = cause.__cause__
    key = getattr(cause, "full_key", None) or "overrides"
    msg = str(getattr(cause, "msg", None) or cause).strip().splitlines()[0]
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


def checked(cfg):
    """``cfg`` after ``config.validate``; a bad value ends the app with ``error: <key>: <why>`` (exit 2)."""
    with reported():
        validate(cfg)
    return cfg


def typed(cfg):
    """The checked config as its dataclasses (``params.py``, ``apps/config.py``): the one conversion; below
    the apps nothing reads a DictConfig."""
    return OmegaConf.to_object(cfg)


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
    """(checked config, run dir) of a ``python -m eco_torchrl.<tool>`` command that composes its config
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
    checked(cfg)
    return cfg, out or Path("outputs") / tool / time.strftime("%Y-%m-%d_%H-%M-%S")
