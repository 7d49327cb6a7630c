"""Bounds on a pickle's work, checked on its opcodes before anything is built.

The restricted unpickler of :mod:`.importers` loads only numpy arrays and
builtin containers, which keeps code from running; it does not keep a tiny
file from costing gigabytes. A pickle may reference one memoised list from
two places at each of 60 levels: 900 bytes that any walk over the result
(``np.asarray``, a comparison, a TOML writer) expands to 2^60 elements. A
``LONG_BINPUT`` of index 2^32 - 1 makes CPython's unpickler allocate a memo
of that many slots.

:func:`check_pickle` runs the opcodes (``pickletools.genops``, which decodes
but builds nothing) on a stack of sizes: each object's size is the elements
a full walk of it visits, a memo reference counting again what it refers to.
It refuses a nesting deeper than ``max_depth``, a total beyond
``max_elements``, a memo index beyond the opcodes read, and a container that
holds itself (longer cycles end as a RecursionError, which the importer
reports).
"""
import io
import pickletools
from dataclasses import dataclass
from typing import NoReturn, cast

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

MAX_DEPTH = 32                 # a calib.pkl nests about 6 deep (dict, list, dict, array, reduce args)
MAX_ELEMENTS = 5_000_000       # a 7-camera calib.pkl holds a few hundred numbers
_BYTES_PER_ELEMENT = 8         # a byte string (an array's buffer) counts as its float64 elements


@dataclass(eq=False)
class _Obj:
    size: int = 1
    depth: int = 1


_MARK = _Obj(size=0, depth=0)

# Opcodes that push one atom; the size of a string or bytes argument goes by its length.
_ATOMS = {"INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT", "NONE",
          "NEWTRUE", "NEWFALSE", "STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "BINUNICODE",
          "SHORT_BINUNICODE", "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8", "BYTEARRAY8",
          "GLOBAL", "STACK_GLOBAL_ARGS", "PERSID"}
_EMPTY = {"EMPTY_LIST", "EMPTY_DICT", "EMPTY_SET"}
_FILL_FROM_MARK = {"APPENDS", "SETITEMS", "ADDITEMS"}
_BUILD_FROM_MARK = {"LIST", "TUPLE", "DICT", "FROZENSET", "INST", "OBJ"}


class PickleBoundsError(InputError):
    """The pickle would cost more than its bounds (depth, elements, memo)."""


def check_pickle(data: bytes, source: StrPath, *, max_depth: int = MAX_DEPTH,
                 max_elements: int = MAX_ELEMENTS) -> None:
    """Raise InputError naming ``source`` if unpickling ``data`` (or walking the result) would be unbounded.

    Parameters
    ----------
    data : bytes
        The whole pickle.
    source : path
        The file, for the messages.
    max_depth : int
        Deepest nesting of containers allowed.
    max_elements : int
        Most elements a full walk of the result may visit (memo references
        count again what they refer to; byte strings count 1 per 8 bytes).
    """
    stack: list[_Obj] = []
    memo: dict[int, _Obj] = {}

    def fail(why: str, pos: int) -> NoReturn:
        raise PickleBoundsError(f"{source}: refused before unpickling: {why} (at byte {pos}); a calibration "
                                f"pickle nests at most {max_depth} deep and holds at most {max_elements:,} elements")

    def pop_to_mark(pos: int) -> list[_Obj]:
        for i in range(len(stack) - 1, -1, -1):
            if stack[i] is _MARK:
                items = stack[i + 1:]
                del stack[i:]
                return items
        fail("an opcode needs a MARK that is not there", pos)

    def pop(pos: int) -> _Obj:
        if not stack or stack[-1] is _MARK:
            fail("an opcode needs an object on an empty stack", pos)
        return stack.pop()

    def fill(target: _Obj, items: list[_Obj], pos: int) -> None:
        for it in items:
            if it is target:
                fail("a container holds itself", pos)
            target.size += it.size
            target.depth = max(target.depth, it.depth + 1)
        if target.depth > max_depth:
            fail(f"containers nest {target.depth} deep", pos)
        if target.size > max_elements:
            fail(f"shared references expand it to more than {target.size:,} elements", pos)

    def new(items: list[_Obj], pos: int) -> _Obj:
        obj = _Obj(size=1, depth=1)
        fill(obj, items, pos)
        return obj

    try:
        ops = pickletools.genops(io.BytesIO(data))
        for n_ops, (op, arg, pos) in enumerate(ops):
            pos = pos or 0
            name = op.name
            if name in ("PROTO", "FRAME", "STOP"):
                if name == "STOP":
                    break
                continue
            if name == "MARK":
                stack.append(_MARK)
            elif name in _ATOMS:
                length = len(arg) if isinstance(arg, (bytes, bytearray, str)) else 0
                size = max(1, length // _BYTES_PER_ELEMENT)
                if size > max_elements:
                    fail(f"a string of {length:,} bytes", pos)
                stack.append(_Obj(size=size))
            elif name == "STACK_GLOBAL":
                pop(pos)
                pop(pos)
                stack.append(_Obj())
            elif name in _EMPTY:
                stack.append(_Obj())
            elif name == "EMPTY_TUPLE":
                stack.append(_Obj())
            elif name in ("APPEND", "SETITEM"):
                items = [pop(pos)] if name == "APPEND" else [pop(pos), pop(pos)]
                if not stack or stack[-1] is _MARK:
                    fail(f"{name} has no container to fill", pos)
                fill(stack[-1], items, pos)
            elif name in _FILL_FROM_MARK:
                items = pop_to_mark(pos)
                if not stack or stack[-1] is _MARK:
                    fail(f"{name} has no container to fill", pos)
                fill(stack[-1], items, pos)
            elif name in _BUILD_FROM_MARK:
                items = pop_to_mark(pos)
                if name == "OBJ" and items:
                    items = items[1:]
                stack.append(new(items, pos))
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                k = int(name[-1])
                items = [pop(pos) for _ in range(k)][::-1]
                stack.append(new(items, pos))
            elif name in ("REDUCE", "NEWOBJ", "NEWOBJ_EX"):
                args = [pop(pos)] if name != "NEWOBJ_EX" else [pop(pos), pop(pos)]
                pop(pos)                                     # the callable (or class)
                stack.append(new(args, pos))                 # BUILD may still add its state
            elif name == "BUILD":
                state = pop(pos)
                if not stack or stack[-1] is _MARK:
                    fail("BUILD has no object", pos)
                fill(stack[-1], [state], pos)
            elif name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
                idx = len(memo) if name == "MEMOIZE" else int(cast(int, arg))
                if idx > n_ops + 1:
                    fail(f"memo index {idx:,} beyond the {n_ops + 1} opcodes read", pos)
                if not stack or stack[-1] is _MARK:
                    fail(f"{name} on an empty stack", pos)
                memo[idx] = stack[-1]
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                ref = memo.get(int(cast(int, arg)))
                if ref is None:
                    fail(f"memo index {arg} was never stored", pos)
                stack.append(ref)                            # counted again wherever it is placed
                if ref.size > max_elements:
                    fail(f"a reference to {ref.size:,} elements", pos)
            elif name == "POP":
                if stack:
                    stack.pop()
            elif name == "POP_MARK":
                pop_to_mark(pos)
            elif name == "DUP":
                if not stack:
                    fail("DUP on an empty stack", pos)
                stack.append(stack[-1])
            elif name in ("EXT1", "EXT2", "EXT4", "BINPERSID", "NEXT_BUFFER", "READONLY_BUFFER"):
                fail(f"opcode {name} is not used by a calibration pickle", pos)
            else:
                fail(f"unknown opcode {name}", pos)
    except PickleBoundsError:
        raise
    except (ValueError, EOFError, IndexError, KeyError, TypeError, OverflowError) as exc:
        raise InputError(f"{source}: not a readable pickle ({exc})") from None
