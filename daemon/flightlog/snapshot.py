"""Snapshots of the control law's internal state, so that replay can start where a file starts.

A flight log usually begins with a controller that has been running (engaged in the air,
standby before), and the service may reach into it (``restart_in_air``). Replay from a fresh
controller would then differ from what was flown. So the recorder stores the controller's
state as JSON at ``start_flight`` (and whenever ``controller_state`` is called), and replay
restores it before the next tick.

The encoding is exact (floats by repr, numpy arrays with their dtype) and safe to read from a
file of unknown origin: no pickle; the only classes it will instantiate are ones defined in
``daemon.control`` (dataclasses, NamedTuples, enums and plain state objects), and they are
filled field by field, never by running their constructors' code.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import json
from typing import Any

import numpy as np

ALLOWED_PREFIX = "daemon.control"
MAX_DEPTH = 32


class SnapshotError(ValueError):
    pass


def _path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _allowed(cls: type) -> bool:
    return cls.__module__ == ALLOWED_PREFIX or cls.__module__.startswith(ALLOWED_PREFIX + ".")


def _attrs(obj: Any) -> dict[str, Any]:
    out = dict(vars(obj)) if hasattr(obj, "__dict__") else {}
    for klass in type(obj).__mro__:
        for name in getattr(klass, "__slots__", ()):
            if name not in ("__dict__", "__weakref__") and hasattr(obj, name):
                out[name] = getattr(obj, name)
    return out


def encode(x: Any, depth: int = 0) -> Any:
    """A JSON-able, exactly invertible form of x (raises SnapshotError if it cannot be)."""
    if depth > MAX_DEPTH:
        raise SnapshotError("state nested too deeply")
    t = type(x)
    if x is None or t in (bool, int, str, float):
        return x
    if isinstance(x, np.ndarray):
        if x.dtype.kind not in "biuf":
            raise SnapshotError(f"numpy array of dtype {x.dtype}")
        return {"nd": x.tolist(), "dtype": x.dtype.str, "shape": list(x.shape)}
    if isinstance(x, np.generic):
        if x.dtype.kind not in "biuf":
            raise SnapshotError(f"numpy scalar of dtype {x.dtype}")
        return {"np": x.dtype.str, "v": x.item()}
    if isinstance(x, enum.Enum):
        if not _allowed(t):
            raise SnapshotError(f"enum {_path(t)} is not from {ALLOWED_PREFIX}")
        return {"enum": _path(t), "name": x.name}
    if isinstance(x, tuple) and hasattr(t, "_fields"):
        if not _allowed(t):
            raise SnapshotError(f"NamedTuple {_path(t)} is not from {ALLOWED_PREFIX}")
        return {"nt": _path(t), "v": [encode(v, depth + 1) for v in x]}
    if t is tuple:
        return {"t": [encode(v, depth + 1) for v in x]}
    if t is list:
        return [encode(v, depth + 1) for v in x]
    if t is dict:
        return {"d": [[encode(k, depth + 1), encode(v, depth + 1)] for k, v in x.items()]}
    if t in (set, frozenset):
        return {"set" if t is set else "fset": [encode(v, depth + 1) for v in x]}
    if _allowed(t) and (dataclasses.is_dataclass(x) or hasattr(x, "__dict__") or hasattr(t, "__slots__")):
        return {"obj": _path(t), "v": {k: encode(v, depth + 1) for k, v in _attrs(x).items()}}
    raise SnapshotError(f"cannot snapshot a {_path(t)}")


def _cls(path: Any) -> type:
    if not isinstance(path, str) or ":" not in path:
        raise SnapshotError(f"bad class reference {path!r}")
    module, qual = path.split(":", 1)
    if not (module == ALLOWED_PREFIX or module.startswith(ALLOWED_PREFIX + ".")):
        raise SnapshotError(f"class {path} is not from {ALLOWED_PREFIX}: refused")
    try:
        obj: Any = importlib.import_module(module)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise SnapshotError(f"class {path} not found ({exc})") from None
    if not isinstance(obj, type):
        raise SnapshotError(f"{path} is not a class")
    return obj


def decode(x: Any, depth: int = 0) -> Any:
    if depth > MAX_DEPTH:
        raise SnapshotError("state nested too deeply")
    if x is None or isinstance(x, (bool, int, str, float)):
        return x
    if isinstance(x, list):
        return [decode(v, depth + 1) for v in x]
    if not isinstance(x, dict) or len(x) == 0:
        raise SnapshotError(f"bad snapshot value {x!r:.60}")
    try:
        if "nd" in x:
            return np.array(x["nd"], dtype=np.dtype(x["dtype"])).reshape(x["shape"])
        if "np" in x:
            return np.dtype(x["np"]).type(x["v"])
        if "enum" in x:
            cls = _cls(x["enum"])
            if not issubclass(cls, enum.Enum):
                raise SnapshotError(f"{x['enum']} is not an enum")
            return cls[x["name"]]
        if "nt" in x:
            cls = _cls(x["nt"])
            if not (issubclass(cls, tuple) and hasattr(cls, "_fields")):
                raise SnapshotError(f"{x['nt']} is not a NamedTuple")
            return tuple.__new__(cls, [decode(v, depth + 1) for v in x["v"]])
        if "t" in x:
            return tuple(decode(v, depth + 1) for v in x["t"])
        if "d" in x:
            return {_hashable(decode(k, depth + 1)): decode(v, depth + 1) for k, v in x["d"]}
        if "set" in x:
            return {_hashable(decode(v, depth + 1)) for v in x["set"]}
        if "fset" in x:
            return frozenset(_hashable(decode(v, depth + 1)) for v in x["fset"])
        if "obj" in x:
            cls = _cls(x["obj"])
            inst = object.__new__(cls)
            fill(inst, {k: decode(v, depth + 1) for k, v in x["v"].items()})
            return inst
    except SnapshotError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SnapshotError(f"bad snapshot value: {exc}") from None
    raise SnapshotError(f"unknown snapshot tag in {sorted(x)!r:.60}")


def _hashable(v: Any) -> Any:
    try:
        hash(v)
    except TypeError:
        raise SnapshotError("unhashable key in a snapshot") from None
    return v


def fill(inst: Any, attrs: dict[str, Any]) -> None:
    """Set attributes without running __setattr__ overrides (frozen dataclasses, slots)."""
    for k, v in attrs.items():
        if not isinstance(k, str) or k.startswith("__"):
            raise SnapshotError(f"bad attribute name {k!r}")
        object.__setattr__(inst, k, v)


def snapshot(controller: Any) -> dict[str, Any]:
    """The controller's whole state, JSON-able (SnapshotError if some part cannot be)."""
    return {"class": _path(type(controller)), "state": encode(_attrs(controller))}


def checksum(obj: dict[str, Any]) -> str:
    """sha256 of a snapshot's canonical JSON: ULog has no checksums, and a damaged state
    would not fail to load, it would make the law misbehave later."""
    import hashlib

    body = json.dumps({"class": obj.get("class"), "state": obj.get("state")}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def restore(controller: Any, obj: dict[str, Any] | str) -> None:
    """Put a snapshot's state into ``controller`` (an instance of the same class)."""
    if isinstance(obj, str):
        try:
            obj = json.loads(obj)
        except ValueError as exc:
            raise SnapshotError(f"controller state is not JSON: {exc}") from None
    if not isinstance(obj, dict) or "class" not in obj or "state" not in obj:
        raise SnapshotError("controller state: missing class/state")
    if obj["class"] != _path(type(controller)):
        raise SnapshotError(f"controller state is for {obj['class']}, replaying with {_path(type(controller))}")
    state = decode(obj["state"])  # the attributes, encoded as a dict
    if not isinstance(state, dict):
        raise SnapshotError("controller state: not a mapping of attributes")
    fill(controller, state)
