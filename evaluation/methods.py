"""Evaluation methods by name: what foresight and controller each one flies with.

``oracle`` (privileged expert-path views + RTVS), ``rtvs-final`` (the true final image +
RTVS, the paper's RTVS baseline), ``cam-axis`` (the final image + the Cam-Axis
controller), ``ip2p:DIR`` (a trained InstructPix2Pix model folder + RTVS), ``warp:DIR``
(a trained warp editor, e.g. the shipped ``models/door_cross``, + RTVS), ``reach-warp:DIR``
(the arm's warp editor, e.g. the shipped ``models/reach``, + RTVS),
``pose-diffusion:DIR`` (a trained action-diffusion policy). New kinds register in
:data:`METHOD_KINDS`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class Method:
    """One column of the results table."""

    spec: str  # as given on the command line: "oracle", "ip2p:runs/x/model"
    key: str  # file-system safe, unique within a run: "oracle", "ip2p-x"
    foresight: str | None  # mission foresight backend (None: the method has its own skill)
    foresight_options: dict[str, Any] = field(default_factory=dict)
    controller: str | None = None
    skill: str | None = None  # replaces imagine_servo (policies that act directly)
    skill_options: dict[str, Any] = field(default_factory=dict)


def _model_dir(kind: str, arg: str) -> Path:
    if not arg:
        raise ValueError(f"--methods: {kind} needs a model folder: {kind}:DIR")
    path = Path(arg).expanduser().resolve()
    if not path.is_dir():
        raise ValueError(f"--methods: {kind}:{arg}: no such folder {str(path)!r}")
    return path


def _key(kind: str, path: Path) -> str:
    name = path.name if path.name != "model" else path.parent.name
    return f"{kind}-{_SAFE.sub('_', name)}"


def _fixed(foresight: str, controller: str) -> Callable[[str, str], Method]:
    def make(spec: str, arg: str) -> Method:
        if arg:
            raise ValueError(f"--methods: {spec!r}: this method takes no argument")
        return Method(spec, spec, foresight, {}, controller)

    return make


def _ip2p(spec: str, arg: str) -> Method:
    path = _model_dir("ip2p", arg)
    return Method(spec, _key("ip2p", path), "ip2p", {"model_dir": str(path)}, "rtvs")


def _warp(spec: str, arg: str) -> Method:
    path = _model_dir("warp", arg)
    return Method(spec, _key("warp", path), "warp", {"model_dir": str(path)}, "rtvs")


def _reach_warp(spec: str, arg: str) -> Method:
    path = _model_dir("reach-warp", arg)
    return Method(spec, _key("reach-warp", path), "reach_warp", {"model_dir": str(path)}, "rtvs")


def _pose_diffusion(spec: str, arg: str) -> Method:
    path = _model_dir("pose-diffusion", arg)
    return Method(
        spec,
        _key("pose-diffusion", path),
        None,
        skill="pose_diffusion",
        skill_options={"model_dir": str(path)},
    )


METHOD_KINDS: dict[str, Callable[[str, str], Method]] = {
    "oracle": _fixed("oracle", "rtvs"),
    "rtvs-final": _fixed("final-image", "rtvs"),
    "cam-axis": _fixed("final-image", "cam-axis"),
    "ip2p": _ip2p,
    "warp": _warp,
    "reach-warp": _reach_warp,
    "pose-diffusion": _pose_diffusion,
}


def parse_methods(text: str) -> list[Method]:
    """``"oracle,rtvs-final,ip2p:DIR"`` -> methods, in order; unknown kinds name the known."""
    out: list[Method] = []
    for spec in (s.strip() for s in text.split(",")):
        if not spec:
            raise ValueError(f"--methods: empty item in {text!r}")
        kind, _, arg = spec.partition(":")
        make = METHOD_KINDS.get(kind)
        if make is None:
            raise ValueError(
                f"--methods: unknown method {kind!r}; known: {', '.join(METHOD_KINDS)}"
            )
        m = make(spec, arg)
        if any(o.key == m.key for o in out):
            raise ValueError(f"--methods: {spec!r} given twice (key {m.key!r})")
        out.append(m)
    return out


def apply_method_options(methods: list[Method], options: list[str]) -> list[Method]:
    """``KIND.KEY=VALUE`` items (``ip2p.steps=20``): extra options of every method of that
    kind, for its foresight backend or its skill; values are YAML scalars. The spec shows
    them, so tables and resumed folders say what was flown."""
    import dataclasses

    import yaml

    extra: dict[str, dict[str, Any]] = {}
    for item in options:
        name, eq, value = item.partition("=")
        kind, dot, key = name.partition(".")
        if not (eq and dot and kind and key):
            raise ValueError(f"--method-option: expected KIND.KEY=VALUE, got {item!r}")
        if kind not in METHOD_KINDS:
            raise ValueError(
                f"--method-option {item!r}: unknown method {kind!r}; known: {', '.join(METHOD_KINDS)}"
            )
        extra.setdefault(kind, {})[key] = yaml.safe_load(value)
    out = []
    for m in methods:
        opts = extra.get(m.spec.partition(":")[0])
        if not opts:
            out.append(m)
            continue
        shown = ", ".join(f"{k}={v}" for k, v in sorted(opts.items()))
        if m.skill is not None:
            m = dataclasses.replace(m, skill_options={**m.skill_options, **opts})
        else:
            m = dataclasses.replace(m, foresight_options={**m.foresight_options, **opts})
        out.append(dataclasses.replace(m, spec=f"{m.spec} ({shown})"))
    unused = set(extra) - {m.spec.partition(":")[0] for m in methods}
    if unused:
        raise ValueError(f"--method-option: no {', '.join(sorted(unused))} method to apply it to")
    return out
