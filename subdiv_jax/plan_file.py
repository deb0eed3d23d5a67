"""Plans saved to and loaded from files: ``sj.save_plan(file, plan)``, ``sj.load_plan(file)``.

The file is an uncompressed numpy ``.npz`` archive with no pickled objects (it loads with
``allow_pickle=False``):

* ``leaf_0``, ``leaf_1``, ...: the plan's device arrays, as they are (integer tables, the bit
  patterns of the weights, the faces of every level, learnable parameters);
* ``structure``: one JSON string describing how the arrays make up the plan (the modules, their
  static fields: table shapes, parameter names) and what the plan knows on the host: scheme,
  levels, options, dtype, vertex counts of every level, the crease and corner tags as given and
  the report. Format version :data:`FORMAT`.

Loading rebuilds the plan from these without redoing its host work: the host faces, the matrices
behind ``plan.matrix()`` (in the plan's dtype) and the limit masks are what the plan's leaves hold,
read from them when asked for (:class:`~subdiv_jax.plan_info.PlanInfo` holds none of them); tangent
masks saved with a plan (``limit=True``, ``tangents=True``) are leaves like the others.
"""

from __future__ import annotations

import io
import json
import mmap
import os
import re
import struct
import zipfile

import jax
import numpy as np

from . import limit_stencils
from .errors import MeshFileError, OptionError
from .level_maps import LevelMap, ParameterMap
from .plan import Plan
from .plan_info import PlanInfo
from .stencil import Stencil, Table

#: Version of the file layout written by :func:`save_plan`.
FORMAT = 1
_MODULES = {cls.__name__: cls for cls in (Plan, LevelMap, ParameterMap, Stencil, Table, limit_stencils.LimitStencils)}


def save_plan(file, plan: Plan) -> None:
    """Write ``plan`` to ``file`` (a path or a binary file object); see the module docstring."""
    if plan.info.batch is not None:
        raise OptionError("save_plan takes one plan, not a stack: save the plans that were stacked")
    arrays: list[np.ndarray] = []
    structure = {"format": FORMAT, "plan": _encode(plan, arrays), "info": _encode_info(plan._host("save_plan"))}
    payload = {f"leaf_{i}": a for i, a in enumerate(arrays)}
    payload["structure"] = np.asarray(json.dumps(structure))
    if isinstance(file, (str, os.PathLike)):
        from .io import atomic_output

        with atomic_output(file) as fh:
            np.savez(fh, **payload)
    else:
        np.savez(file, **payload)


def load_plan(file) -> Plan:
    """Read a plan written by :func:`save_plan`.

    Raises:
        MeshFileError: the file is missing, not a plan file, of another format version, or with
            a field this version does not know.
    """
    try:
        members = _members(file)
        structure = json.loads(str(members["structure"]))
        arrays = {k: v for k, v in members.items() if k.startswith("leaf_")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise MeshFileError(f"{file}: not a subdiv_jax plan file ({e})") from None
    if structure.get("format") != FORMAT:
        raise MeshFileError(f"{file}: plan file format {structure.get('format')!r}, this version reads {FORMAT}")
    # waited for: the copies read views of the memory-mapped file, which closes when they go
    device = dict(zip(arrays, jax.block_until_ready(jax.device_put(list(arrays.values())))))
    try:
        return _decode(structure["plan"], device, _decode_info(structure["info"]))
    except ValueError as e:  # a field this version does not know (a parameter term's basis)
        raise MeshFileError(f"{file}: not a plan this version reads ({e})") from None


def _members(file) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` archive ``file`` as views of its bytes (memory-mapped for a
    path): every member is stored uncompressed, so each array lies at a known offset and is read
    without ``np.load``'s chunked copies, CRC checks and header evaluation (most of a load's
    time; ``benchmarks/README.md``). The views live only while the plan is decoded: its device
    arrays are copies. Other archives (compressed ones)
    are read by ``np.load``."""
    if isinstance(file, (str, os.PathLike)):
        with open(file, "rb") as fh:
            data = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if os.fstat(fh.fileno()).st_size else b""
    else:
        data = file.read()
    with zipfile.ZipFile(io.BytesIO(data) if isinstance(data, bytes) else data) as archive:
        infos = archive.infolist()
    if any(info.compress_type != zipfile.ZIP_STORED for info in infos):
        with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    return {info.filename.removesuffix(".npy"): _stored_array(data, info) for info in infos}


#: The ``.npy`` header numpy writes, parsed without ``ast.literal_eval`` (1 ms a member).
_NPY_HEADER = re.compile(rb"\{'descr': '([<>|=]?[a-zA-Z]\d*)', 'fortran_order': (True|False), 'shape': \(([\d, ]*)\), \}")


def _stored_array(data, info: zipfile.ZipInfo) -> np.ndarray:
    """The ``.npy`` member ``info`` of a stored zip archive ``data``, as a view of its bytes."""
    name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26: info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    magic = data[start: start + 8]
    if magic[:6] != b"\x93NUMPY" or magic[6] not in (1, 2, 3):
        raise ValueError(f"member {info.filename} is not a .npy array")
    size = 2 if magic[6] == 1 else 4
    header_len = int.from_bytes(data[start + 8: start + 8 + size], "little")
    offset = start + 8 + size + header_len
    match = _NPY_HEADER.match(data[start + 8 + size: offset])
    if match:
        dtype = np.dtype(match[1].decode())
        fortran = match[2] == b"True"
        shape = tuple(int(n) for n in match[3].split(b",") if n.strip())
    else:  # another writer's layout: numpy's own parser
        header = io.BytesIO(data[start: offset])
        version = np.lib.format.read_magic(header)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(header)
    if dtype.hasobject:
        raise ValueError("object arrays are not plan data")
    count = int(np.prod(shape, dtype=np.int64))
    if offset - start + count * dtype.itemsize > info.file_size:
        raise ValueError(f"member {info.filename} is truncated")
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape, order="F" if fortran else "C")


def plan_bytes(plan: Plan) -> bytes:
    """:func:`save_plan` into bytes (what a pickled plan carries)."""
    buf = io.BytesIO()
    save_plan(buf, plan)
    return buf.getvalue()


def plan_from_bytes(data: bytes) -> Plan:
    """:func:`load_plan` from bytes."""
    return load_plan(io.BytesIO(data))


def _encode(obj, arrays: list):
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    if isinstance(obj, PlanInfo):
        return {"info": True}
    if isinstance(obj, tuple):
        return {"tuple": [_encode(x, arrays) for x in obj]}
    if isinstance(obj, dict):
        return {"dict": {k: _encode(v, arrays) for k, v in obj.items()}}
    if type(obj).__name__ in _MODULES:
        fields = {f: _encode(getattr(obj, f), arrays) for f in obj.__dataclass_fields__}
        return {"module": type(obj).__name__, "fields": fields}
    arrays.append(np.asarray(obj))
    return {"array": len(arrays) - 1}


def _decode(node, arrays: dict, info: PlanInfo):
    if node is None or isinstance(node, (str, int, float, bool)):
        return node
    if "info" in node:
        return info
    if "tuple" in node:
        return tuple(_decode(x, arrays, info) for x in node["tuple"])
    if "dict" in node:
        return {k: _decode(v, arrays, info) for k, v in node["dict"].items()}
    if "module" in node:
        fields = {k: _decode(v, arrays, info) for k, v in node["fields"].items()}
        return _MODULES[node["module"]](**fields)
    return arrays[f"leaf_{node['array']}"]


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return {"ndarray": x.tolist(), "dtype": x.dtype.name}
    if isinstance(x, np.generic):
        return x.item()
    return x


def _restored(x):
    if isinstance(x, dict):
        if set(x) == {"ndarray", "dtype"}:
            return np.asarray(x["ndarray"], dtype=x["dtype"])
        return {k: _restored(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_restored(v) for v in x]
    return x


def _encode_info(info: PlanInfo) -> dict:
    return {
        "scheme": info.scheme,
        "levels": info.levels,
        "options": _jsonable(info.options),
        "evaluation": info.evaluation,
        "dtype": np.dtype(info.dtype).name,
        "n_vertices": list(info.n_vertices),
        "tags": _jsonable(info.tags),
        "report": _jsonable(info.report),
        "limit": info.key[3],
    }


def _decode_info(meta: dict) -> PlanInfo:
    """The plan's :class:`PlanInfo` (no host faces, matrices or masks: the leaves hold them)."""
    return PlanInfo(
        scheme=meta["scheme"],
        levels=meta["levels"],
        options=_restored(meta["options"]),
        n_vertices=tuple(meta["n_vertices"]),
        report=_restored(meta["report"]),
        evaluation=meta["evaluation"],
        dtype=np.dtype(meta["dtype"]),
        tags=_restored(meta["tags"]),
        limit_positions=meta["limit"],
    )
