"""What plugins declare, learned by importing and creating them in a child process.

A plugin's module and constructor are third-party code: they may raise SystemExit or
KeyboardInterrupt, print to stdout, or end their process with ``os._exit``, which no
``except`` can catch. :func:`declare` imports and creates each plugin in a spawned child
process, so that whatever one does there, pedbench's own process carries on and reports it
as that plugin's failure. One child creates the plugins one after another and answers after
each; when a child ends without answering, the plugin it was creating is the one that ended
it, and a fresh child takes on the rest. What a plugin prints in the child goes to stderr.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from benchmark import registry
from benchmark.errors import RegistryError
from benchmark.protocol import PredictorError, is_trainable, requirements


def declare(tasks: Sequence[tuple[registry.PluginInfo, Mapping[str, Any]]]
            ) -> list[registry.PredictorListing]:
    """A listing of each (plugin, config) of ``tasks``, in order: what the predictor created
    as ``factory(**config)`` declares, or the failure to import or create it (``error`` one
    line for the list table, ``detail`` one sentence naming the plugin and its
    distribution)."""
    answers: list[registry.PredictorListing] = []
    context = multiprocessing.get_context("spawn")
    while len(answers) < len(tasks):
        todo = [(info, dict(config)) for info, config in tasks[len(answers):]]
        receiver, sender = context.Pipe(duplex=False)
        child = context.Process(target=_child, args=(sender, todo), name="pedbench-plugins")
        child.start()
        sender.close()
        try:
            while len(answers) < len(tasks):
                answers.append(receiver.recv())
        except EOFError:  # the child ended before answering for tasks[len(answers)]
            pass
        finally:
            receiver.close()
            child.join(timeout=5)
            if child.is_alive():  # interrupted here, or a plugin that will not let go
                child.kill()
                child.join()
        if len(answers) < len(tasks):
            answers.append(_ended(tasks[len(answers)][0], child.exitcode))
    return answers


def _ended(info: registry.PluginInfo, exitcode: int | None) -> registry.PredictorListing:
    how = (f"killed by signal {-exitcode}" if exitcode is not None and exitcode < 0
           else f"exit status {exitcode}")
    error = f"ended the process importing and creating it ({how})"
    return registry.PredictorListing(info, None, None, error,
                                     detail=f"predictor {info.describe()} {error}")


def _child(sender: Any, tasks: list[tuple[registry.PluginInfo, dict[str, Any]]]) -> None:
    """Create each plugin and send its listing. Ctrl-C is the parent's to handle (it ends
    this process), so a KeyboardInterrupt here is a plugin's own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        sys.stdout.flush()
        os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):  # no real file descriptors
        pass
    sys.stdout = sys.stderr
    for info, config in tasks:
        sender.send(one(info, config))
    sender.close()


def one(info: registry.PluginInfo, config: Mapping[str, Any], *,
        everything: bool = True) -> registry.PredictorListing:
    """The listing of ``info`` created with ``config`` in this process. With
    ``everything`` (a child process) any exception is the plugin's failure; without it a
    KeyboardInterrupt is left to the caller, which alone can tell it from Ctrl-C."""
    caught: tuple[type[BaseException], ...] = (BaseException,) if everything else \
        (Exception, SystemExit)
    try:
        predictor = registry.instantiate(info, config)
        requires = tuple(sorted(requirements(predictor)))
        return registry.PredictorListing(info, frozenset(predictor.inputs),
                                         is_trainable(predictor), None, requires)
    except (RegistryError, PredictorError) as exc:
        cause = exc.__cause__
        error = registry.one_line(cause) if cause is not None else str(exc)
        detail = str(exc) if isinstance(exc, RegistryError) else \
            f"predictor {info.describe()}: {exc}"
        return registry.PredictorListing(info, None, None, error, detail=detail)
    except caught as exc:  # noqa: B036 - whatever the plugin raised, SystemExit included
        error = registry.one_line(exc)
        return registry.PredictorListing(
            info, None, None, error,
            detail=f"predictor {info.describe()} could not be imported or created: {error}")
