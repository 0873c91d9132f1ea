"""MuJoCo's C functions and memory, reached from compiled kernels by address.

A kernel that calls MuJoCo through the Python bindings pays the interpreter and the bindings' argument checks on
every call: near the table an IK step made some twenty such calls (mj_geomDistance per pair in range,
mj_jacBody per body), 1.5-3 us each for a fraction of that in C. These intrinsics call the very same C functions
from numba code. The function's address and the mjModel* and mjData* are arguments (`ADDRESSES`, `address`),
never constants compiled in, so the kernels that use them stay cacheable on disk like the others.

`voidptr` turns an address into a pointer for numba.carray: a kernel given a table of (address, length) rows
reads MjData's arrays from one int64 array instead of one argument each (a compiled call pays ~0.15-0.3 us for
each array it is passed: a recorded tick passed six).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from vrx_sim.errors import ConfigurationError

_FUNCTIONS = ("mj_geomDistance", "mj_jacBody", "mj_kinematics", "mj_comPos")
GEOM_DISTANCE, JAC_BODY, KINEMATICS, COM_POS = range(len(_FUNCTIONS))  # their slots in ADDRESSES


def _library() -> ctypes.CDLL:
    """The shared library the bindings loaded (the same file, so dlopen returns the same instance)."""
    folder = Path(mujoco.__file__).parent
    found = sorted(folder.glob("libmujoco*")) + sorted(folder.glob("mujoco.dll"))
    if not found:
        raise ConfigurationError(f"MuJoCo's shared library is not in {folder}: reinstall the mujoco package")
    lib = ctypes.CDLL(str(found[0]))
    lib.mj_versionString.restype = ctypes.c_char_p
    loaded = lib.mj_versionString().decode()
    if loaded != mujoco.mj_versionString():
        raise ConfigurationError(f"{found[0]} is MuJoCo {loaded}, the bindings are {mujoco.mj_versionString()}")
    return lib


_LIB = _library()
ADDRESSES = np.array([ctypes.cast(getattr(_LIB, name), ctypes.c_void_p).value for name in _FUNCTIONS], dtype=np.int64)


if not (hasattr(mujoco.MjModel, "_address") and hasattr(mujoco.MjData, "_address")):  # pragma: no cover
    raise ConfigurationError(
        f"mujoco {mujoco.__version__}'s bindings do not expose the mjModel*/mjData* (_address): "
        "install the version the lock file names"
    )


def address(obj: mujoco.MjModel | mujoco.MjData) -> int:
    """The mjModel* or mjData* behind a bindings object (valid while the object lives)."""
    return int(obj._address)


_VOID = ir.VoidType()
_DOUBLE = ir.DoubleType()
_PTR = ir.IntType(8).as_pointer()
_DOUBLES = _DOUBLE.as_pointer()
_INT = ir.IntType(32)


def _integers(*tys: Any) -> bool:
    return all(isinstance(t, types.Integer) for t in tys)


def _pointer(context: Any, builder: Any, value: Any, ty: Any, to: ir.Type) -> Any:
    return builder.inttoptr(context.cast(builder, value, ty, types.uint64), to)


# The C parameters the intrinsics pass: how each is declared, and how a numba value becomes one.
_PARAMS: dict[str, tuple[ir.Type, Callable[[Any, Any, Any, Any], Any]]] = {
    "ptr": (_PTR, lambda context, builder, value, ty: _pointer(context, builder, value, ty, _PTR)),
    "doubles": (_DOUBLES, lambda context, builder, value, ty: _pointer(context, builder, value, ty, _DOUBLES)),
    "int": (_INT, lambda context, builder, value, ty: context.cast(builder, value, ty, types.int32)),
    "double": (_DOUBLE, lambda context, builder, value, ty: context.cast(builder, value, ty, types.float64)),
}


def _c_call(context: Any, builder: Any, signature: Any, args: Any, ret: ir.Type, params: tuple[str, ...]) -> Any:
    """The call of the C function at the address args[0] with args[1:] as its params (kinds of `_PARAMS`)."""
    t = signature.args
    values = [_PARAMS[kind][1](context, builder, args[i + 1], t[i + 1]) for i, kind in enumerate(params)]
    function = ir.FunctionType(ret, [_PARAMS[kind][0] for kind in params])
    fn = builder.inttoptr(context.cast(builder, args[0], t[0], types.uint64), function.as_pointer())
    return builder.call(fn, values)


def _geom_distance(typingctx: Any, fn: Any, m: Any, d: Any, g1: Any, g2: Any, distmax: Any, fromto: Any) -> Any:
    """mj_geomDistance(m, d, g1, g2, distmax, fromto): `fn` its address, m, d and fromto addresses."""
    if not (_integers(fn, m, d, g1, g2, fromto) and isinstance(distmax, types.Float)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return _c_call(context, builder, signature, args, _DOUBLE, ("ptr", "ptr", "int", "int", "double", "doubles"))

    return types.float64(fn, m, d, g1, g2, distmax, fromto), codegen


def _jac_body(typingctx: Any, fn: Any, m: Any, d: Any, jacp: Any, jacr: Any, body: Any) -> Any:
    """mj_jacBody(m, d, jacp, jacr, body): `fn` its address, m, d, jacp and jacr addresses."""
    if not _integers(fn, m, d, jacp, jacr, body):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        _c_call(context, builder, signature, args, _VOID, ("ptr", "ptr", "doubles", "doubles", "int"))
        return context.get_dummy_value()

    return types.void(fn, m, d, jacp, jacr, body), codegen


def _model_data(typingctx: Any, fn: Any, m: Any, d: Any) -> Any:
    """A void function of (m, d), such as mj_kinematics or mj_comPos: `fn` its address."""
    if not _integers(fn, m, d):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        _c_call(context, builder, signature, args, _VOID, ("ptr", "ptr"))
        return context.get_dummy_value()

    return types.void(fn, m, d), codegen


def _voidptr(typingctx: Any, value: Any) -> Any:
    """An address (an integer) as a void pointer."""
    if not _integers(value):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return _pointer(context, builder, args[0], signature.args[0], _PTR)

    return types.voidptr(value), codegen


# Called from compiled code only (numba types the arguments); typed here as what they are to a kernel.
geom_distance: Callable[..., float] = intrinsic(_geom_distance)
jac_body: Callable[..., None] = intrinsic(_jac_body)
model_data: Callable[..., None] = intrinsic(_model_data)
voidptr: Callable[..., Any] = intrinsic(_voidptr)
