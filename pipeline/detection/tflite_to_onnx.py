"""Convert a float TFLite model (the BlazePose pair shipped with mediapipe) to ONNX.

The .tflite flatbuffer is read with the generated accessors of the ``tflite``
package; the graph is rebuilt with ``onnx.helper``. Only the operators that the
BlazePose detector and landmark models use are supported (listed in
``SUPPORTED_OPS``); anything else raises :class:`InputError` naming the operator.

Layout: TFLite activations are NHWC, ONNX convolutions are NCHW. Every 4-D
activation lives in NCHW inside the ONNX graph; a transpose is inserted only
where an operator needs the TFLite layout (reshape) and at the graph's inputs
and outputs, so the ONNX model takes and returns tensors exactly as TFLite does.
Constant subgraphs (fp16 weights behind DEQUANTIZE, sparse weights behind
DENSIFY) are folded into float32 initialisers at conversion time.

The batch axis can be made dynamic (``dynamic_batch=True``) so several crops go
through one inference call; TFLite itself fixes it to 1.
"""
import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, atomic_path

if TYPE_CHECKING:
    import onnx
    import tflite  # no type information: its classes read as Any

# A sparse constant as :func:`densify` takes it: values, shape, traversal_order, dims, block_map.
_Sparse = dict[str, Any]
# What a TFLite buffer holds: an array (TFLite layout), a sparse constant, or nothing (computed).
_Const = NDArray[Any] | _Sparse

SUPPORTED_OPS = ("ADD", "CONCATENATION", "CONV_2D", "DENSIFY", "DEPTH_TO_SPACE", "DEPTHWISE_CONV_2D",
                 "DEQUANTIZE", "LOGISTIC", "MAX_POOL_2D", "MUL", "PAD", "RELU", "RELU6", "RESHAPE",
                 "RESIZE_BILINEAR")

# NHWC axis -> NCHW axis, and the permutations between them.
_NHWC_TO_NCHW_AXIS = (0, 2, 3, 1)
_TO_NCHW = (0, 3, 1, 2)
_TO_NHWC = (0, 2, 3, 1)
_OPSET = 17


def _tflite() -> ModuleType:
    try:
        import tflite
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise InputError("converting BlazePose needs the 'tflite' package: "
                         "pip install 'sportspose[blazepose]'") from None
    return tflite


def _enum_names(enum_cls: type) -> dict[int, str]:
    return {v: k for k, v in vars(enum_cls).items() if not k.startswith("_") and isinstance(v, int)}


def _options(op: "tflite.Operator", cls: type) -> Any:
    table = op.BuiltinOptions()
    opts = cls()
    opts.Init(table.Bytes, table.Pos)
    return opts


def _np_dtype(tfl: ModuleType, code: int) -> type[np.generic]:
    t = tfl.TensorType
    table: dict[int, type[np.generic]] = {t.FLOAT32: np.float32, t.FLOAT16: np.float16, t.INT32: np.int32,
                                          t.INT64: np.int64, t.INT8: np.int8, t.UINT8: np.uint8, t.INT16: np.int16}
    if code not in table:
        raise InputError(f"tensor type {_enum_names(t).get(code, code)} is not supported")
    return table[code]


def _index_vector(tfl: ModuleType, union_type: int, table: "tflite.Table") -> NDArray[np.int64]:
    """Read one SparseIndexVector union member as an int64 array."""
    kinds = {tfl.SparseIndexVector.Int32Vector: tfl.Int32Vector,
             tfl.SparseIndexVector.Uint16Vector: tfl.Uint16Vector,
             tfl.SparseIndexVector.Uint8Vector: tfl.Uint8Vector}
    vec = kinds[union_type]()
    vec.Init(table.Bytes, table.Pos)
    return vec.ValuesAsNumpy().astype(np.int64)


def densify(values: NDArray[Any], shape: tuple[int, ...], traversal_order: Sequence[int],
            dims: Sequence[Mapping[str, Any]], block_map: Sequence[int] = ()) -> NDArray[Any]:
    """Expand a TFLite sparse tensor (TACO-style format) to a dense array.

    Parameters
    ----------
    values : ndarray, shape (n_stored,)
        The stored (non-zero) values in traversal order.
    shape : tuple of int
        Dense shape of the tensor.
    traversal_order : sequence of int, length n_dims + n_blocks
        Order in which the (original and block) dimensions are stored.
    dims : list of dict
        One per traversed dimension: ``{"dense_size": int}`` for a dense one or
        ``{"segments": ndarray, "indices": ndarray}`` for a compressed (CSR) one.
    block_map : sequence of int
        Original dimension that each block dimension subdivides.
    """
    n = len(shape)
    block_size = {}
    for k, orig in enumerate(block_map):
        level = list(traversal_order).index(n + k)
        block_size[orig] = dims[level]["dense_size"]
    pos = np.zeros(1, dtype=np.int64)            # storage position of each partial path
    coords = np.zeros((1, len(traversal_order)), dtype=np.int64)
    for level, dim in enumerate(dims):
        if "dense_size" in dim:
            size = dim["dense_size"]
            step = np.arange(size)
            pos = (pos[:, None] * size + step[None, :]).ravel()
            coords = np.repeat(coords, size, axis=0)
            coords[:, level] = np.tile(step, len(coords) // size)
        else:
            seg, idx = dim["segments"], dim["indices"]
            counts = seg[pos + 1] - seg[pos]
            parents = np.repeat(np.arange(len(pos)), counts)
            first = np.cumsum(counts) - counts
            pos = np.repeat(seg[pos], counts) + np.arange(counts.sum()) - np.repeat(first, counts)
            coords = coords[parents]
            coords[:, level] = idx[pos]
    dense_index = np.zeros((len(pos), n), dtype=np.int64)
    for level, dim_id in enumerate(traversal_order):
        if dim_id < n:
            dense_index[:, dim_id] += coords[:, level] * block_size.get(dim_id, 1)
        else:
            dense_index[:, block_map[dim_id - n]] += coords[:, level]
    out = np.zeros(shape, dtype=values.dtype)
    out[tuple(dense_index.T)] = values[pos]
    return out


class _Graph:
    """ONNX nodes under construction, with the layout of each value."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self.layout: dict[str, str] = {}
        self._n = 0

    def name(self, hint: str) -> str:
        self._n += 1
        return f"{hint}__{self._n}"

    def const(self, array: NDArray[Any] | np.generic, hint: str = "const") -> str:
        from onnx import numpy_helper
        name = self.name(hint)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op: str, inputs: Sequence[str], hint: str, **attrs: Any) -> str:
        from onnx import helper
        out = self.name(hint)
        self.nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out


def _pads_same(in_size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
    """TFLite SAME padding along one axis: (before, after); the extra pixel goes after."""
    out = -(-in_size // stride)
    total = max((out - 1) * stride + (kernel - 1) * dilation + 1 - in_size, 0)
    return total // 2, total - total // 2


class _Converter:
    def __init__(self, buf: bytes, *, dynamic_batch: bool) -> None:
        tfl = self.tfl = _tflite()
        self.model = tfl.Model.GetRootAsModel(buf, 0)
        if self.model.SubgraphsLength() != 1:
            raise InputError(f"the model has {self.model.SubgraphsLength()} subgraphs; only 1 is supported")
        self.g = self.model.Subgraphs(0)
        self.op_names = _enum_names(tfl.BuiltinOperator)
        self.act_names = _enum_names(tfl.ActivationFunctionType)
        self.dynamic_batch = dynamic_batch
        self.out = _Graph()
        self.consts: dict[int, _Const] = {}      # tflite tensor index -> ndarray in TFLite layout
        # tflite tensor index -> ONNX value name (NCHW when 4-D); ("nhwc", index) -> its NHWC transpose
        self.values: dict[int | tuple[str, int], str] = {}

    # ----- tensors -----
    def tensor(self, i: int) -> "tflite.Tensor":
        return self.g.Tensors(i)

    def shape(self, i: int) -> tuple[int, ...]:
        return tuple(int(s) for s in self.tensor(i).ShapeAsNumpy()) if self.tensor(i).ShapeLength() else ()

    def _buffer(self, i: int) -> _Const | None:
        t = self.tensor(i)
        buf = self.model.Buffers(t.Buffer())
        if buf is None or buf.DataLength() == 0:
            return None
        data = buf.DataAsNumpy().tobytes()
        raw = np.frombuffer(data, dtype=_np_dtype(self.tfl, t.Type()))
        sp = t.Sparsity()
        if sp is None:
            return raw.reshape(self.shape(i))
        dims: list[dict[str, Any]] = []
        for k in range(sp.DimMetadataLength()):
            dm = sp.DimMetadata(k)
            if dm.Format() == self.tfl.DimensionType.DENSE:
                dims.append({"dense_size": int(dm.DenseSize())})
            else:
                dims.append({"segments": _index_vector(self.tfl, dm.ArraySegmentsType(), dm.ArraySegments()),
                             "indices": _index_vector(self.tfl, dm.ArrayIndicesType(), dm.ArrayIndices())})
        block_map = tuple(sp.BlockMapAsNumpy()) if sp.BlockMapLength() else ()
        return {"values": raw, "traversal_order": tuple(sp.TraversalOrderAsNumpy()), "dims": dims,
                "block_map": block_map, "shape": self.shape(i)}

    def const_of(self, i: int) -> _Const | None:
        if i in self.consts:
            return self.consts[i]
        value = self._buffer(i)
        if value is not None:
            self.consts[i] = value
        return value

    def value(self, i: int, *, layout: str = "nchw") -> str:
        """The ONNX name of tensor ``i``; 4-D values in ``layout`` ("nchw" or "nhwc")."""
        if i not in self.values:
            arr = self.const_of(i)
            if arr is None or isinstance(arr, dict):
                raise InputError(f"tensor {self.tensor(i).Name().decode()} is used before it is computed")
            arr = np.asarray(arr, dtype=np.float32) if arr.dtype == np.float16 else arr
            nchw = arr.transpose(_TO_NCHW) if arr.ndim == 4 else arr
            self.values[i] = self.out.const(nchw, "w")
        name = self.values[i]
        if layout == "nhwc" and len(self.shape(i)) == 4:
            key = ("nhwc", i)
            if key not in self.values:
                self.values[key] = self.out.node("Transpose", [name], "to_nhwc", perm=list(_TO_NHWC))
            name = self.values[key]
        return name

    def fused(self, name: str, code: int) -> str:
        act = self.act_names.get(code, code)
        if act == "NONE":
            return name
        if act == "RELU":
            return self.out.node("Relu", [name], "relu")
        if act == "RELU6":
            return self.out.node("Clip", [name, self.out.const(np.float32(0)), self.out.const(np.float32(6))], "relu6")
        if act == "RELU_N1_TO_1":
            return self.out.node("Clip", [name, self.out.const(np.float32(-1)), self.out.const(np.float32(1))], "relu1")
        if act == "TANH":
            return self.out.node("Tanh", [name], "tanh")
        raise InputError(f"fused activation {act} is not supported")

    # ----- operators -----
    def convert(self) -> "onnx.ModelProto":
        unsupported = set()
        for k in range(self.g.OperatorsLength()):
            op = self.g.Operators(k)
            code = self.model.OperatorCodes(op.OpcodeIndex())
            opname = self.op_names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
            if opname not in SUPPORTED_OPS:
                unsupported.add(opname if opname != "CUSTOM" else f"CUSTOM:{code.CustomCode().decode()}")
                continue
            ins = [int(i) for i in op.InputsAsNumpy()]
            outs = [int(i) for i in op.OutputsAsNumpy()]
            getattr(self, f"op_{opname.lower()}")(op, ins, outs)
        if unsupported:
            raise InputError(f"TFLite operators not supported by the converter: {', '.join(sorted(unsupported))} "
                             f"(supported: {', '.join(SUPPORTED_OPS)})")
        return self.build()

    def _set(self, i: int, name: str) -> None:
        self.values[i] = name

    def op_dequantize(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        src = self.const_of(ins[0])
        if src is None:
            raise InputError("DEQUANTIZE of a computed tensor is not supported (only constant weights)")
        if isinstance(src, dict):
            raise InputError("DEQUANTIZE of a still-sparse tensor")
        t = self.tensor(ins[0])
        if src.dtype == np.float16:
            value = src.astype(np.float32)
        else:
            q = t.Quantization()
            scale, zero = q.ScaleAsNumpy().astype(np.float32), q.ZeroPointAsNumpy().astype(np.float32)
            axis = q.QuantizedDimension()
            bshape = [1] * src.ndim
            if scale.size > 1:
                bshape[axis] = scale.size
            value = (src.astype(np.float32) - zero.reshape(bshape)) * scale.reshape(bshape)
        self.consts[outs[0]] = value

    def op_densify(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        sp = self.const_of(ins[0])
        if not isinstance(sp, dict):
            raise InputError("DENSIFY of a tensor that is not sparse")
        self.consts[outs[0]] = densify(sp["values"], sp["shape"], sp["traversal_order"], sp["dims"],
                                       sp["block_map"])

    def _conv(self, ins: list[int], outs: list[int], opts: Any, *, depthwise: bool) -> None:
        x_shape = self.shape(ins[0])
        w = np.asarray(self.const_of(ins[1]), dtype=np.float32)
        if depthwise:
            groups = x_shape[3]
            kh, kw = w.shape[1], w.shape[2]
            w = w.transpose(3, 0, 1, 2)          # [1,kh,kw,C*m] -> [C*m,1,kh,kw]
        else:
            groups = 1
            kh, kw = w.shape[1], w.shape[2]
            w = w.transpose(0, 3, 1, 2)          # [O,kh,kw,I] -> [O,I,kh,kw]
        sh, sw = opts.StrideH(), opts.StrideW()
        dh, dw = opts.DilationHFactor() or 1, opts.DilationWFactor() or 1
        if opts.Padding() == self.tfl.Padding.SAME:
            (pt, pb), (pl, pr) = _pads_same(x_shape[1], kh, sh, dh), _pads_same(x_shape[2], kw, sw, dw)
        else:
            pt = pb = pl = pr = 0
        inputs = [self.value(ins[0]), self.out.const(w, "w")]
        if len(ins) > 2 and ins[2] >= 0:
            inputs.append(self.out.const(np.asarray(self.const_of(ins[2]), dtype=np.float32), "b"))
        y = self.out.node("Conv", inputs, "conv", kernel_shape=[kh, kw], strides=[sh, sw],
                          dilations=[dh, dw], pads=[pt, pl, pb, pr], group=groups)
        self._set(outs[0], self.fused(y, opts.FusedActivationFunction()))

    def op_conv_2d(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._conv(ins, outs, _options(op, self.tfl.Conv2DOptions), depthwise=False)

    def op_depthwise_conv_2d(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._conv(ins, outs, _options(op, self.tfl.DepthwiseConv2DOptions), depthwise=True)

    def _binary(self, op: "tflite.Operator", ins: list[int], outs: list[int], onnx_op: str, opts_cls: type) -> None:
        rank = len(self.shape(outs[0]))
        names = []
        for i in ins:
            c = self.const_of(i)
            if c is not None and not isinstance(c, dict) and rank == 4 and c.ndim < 4:
                c = np.asarray(c, dtype=np.float32)
                c = c.reshape((1,) * (4 - c.ndim) + c.shape).transpose(_TO_NCHW)
                names.append(self.out.const(c, "c"))
            else:
                names.append(self.value(i))
        y = self.out.node(onnx_op, names, onnx_op.lower())
        self._set(outs[0], self.fused(y, _options(op, opts_cls).FusedActivationFunction()))

    def op_add(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._binary(op, ins, outs, "Add", self.tfl.AddOptions)

    def op_mul(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._binary(op, ins, outs, "Mul", self.tfl.MulOptions)

    def op_relu(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._set(outs[0], self.out.node("Relu", [self.value(ins[0])], "relu"))

    def op_relu6(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._set(outs[0], self.fused(self.value(ins[0]), self.tfl.ActivationFunctionType.RELU6))

    def op_logistic(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        self._set(outs[0], self.out.node("Sigmoid", [self.value(ins[0])], "sigmoid"))

    def op_pad(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        pads = np.asarray(self.const_of(ins[1]), dtype=np.int64)       # (rank, 2) in TFLite order
        if pads.shape[0] == 4:
            pads = pads[list(_TO_NCHW)]
        onnx_pads = np.concatenate([pads[:, 0], pads[:, 1]])
        self._set(outs[0], self.out.node("Pad", [self.value(ins[0]), self.out.const(onnx_pads, "pads")],
                                         "pad", mode="constant"))

    def op_max_pool_2d(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        opts = _options(op, self.tfl.Pool2DOptions)
        x_shape = self.shape(ins[0])
        kh, kw, sh, sw = opts.FilterHeight(), opts.FilterWidth(), opts.StrideH(), opts.StrideW()
        if opts.Padding() == self.tfl.Padding.SAME:
            (pt, pb), (pl, pr) = _pads_same(x_shape[1], kh, sh, 1), _pads_same(x_shape[2], kw, sw, 1)
        else:
            pt = pb = pl = pr = 0
        y = self.out.node("MaxPool", [self.value(ins[0])], "maxpool", kernel_shape=[kh, kw],
                          strides=[sh, sw], pads=[pt, pl, pb, pr])
        self._set(outs[0], self.fused(y, opts.FusedActivationFunction()))

    def op_resize_bilinear(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        opts = _options(op, self.tfl.ResizeBilinearOptions)
        if opts.AlignCorners():
            mode = "align_corners"
        elif opts.HalfPixelCenters():
            mode = "half_pixel"
        else:
            mode = "asymmetric"
        (_, h0, w0, _), (_, h1, w1, _) = self.shape(ins[0]), self.shape(outs[0])
        scales = np.array([1, 1, h1 / h0, w1 / w0], dtype=np.float32)
        empty = ""
        self._set(outs[0], self.out.node("Resize", [self.value(ins[0]), empty, self.out.const(scales, "scales")],
                                         "resize", mode="linear", coordinate_transformation_mode=mode))

    def op_depth_to_space(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        block = _options(op, self.tfl.DepthToSpaceOptions).BlockSize()
        # TFLite's NHWC depth_to_space orders channels as ONNX's DCR mode.
        self._set(outs[0], self.out.node("DepthToSpace", [self.value(ins[0])], "d2s",
                                         blocksize=block, mode="DCR"))

    def op_reshape(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        target = list(self.shape(outs[0]))
        if self.dynamic_batch and target and target[0] == 1:
            target[0] = -1
        y = self.out.node("Reshape", [self.value(ins[0], layout="nhwc"),
                                      self.out.const(np.array(target, dtype=np.int64), "shape")], "reshape")
        if len(target) == 4:
            y = self.out.node("Transpose", [y], "to_nchw", perm=list(_TO_NCHW))
        self._set(outs[0], y)

    def op_concatenation(self, op: "tflite.Operator", ins: list[int], outs: list[int]) -> None:
        opts = _options(op, self.tfl.ConcatenationOptions)
        rank = len(self.shape(outs[0]))
        axis = opts.Axis() % rank
        if rank == 4:
            axis = _NHWC_TO_NCHW_AXIS[axis]
        y = self.out.node("Concat", [self.value(i) for i in ins], "concat", axis=axis)
        self._set(outs[0], self.fused(y, opts.FusedActivationFunction()))

    # ----- graph -----
    def build(self) -> "onnx.ModelProto":
        from onnx import TensorProto, helper
        inputs, outputs = [], []
        graph_inputs = [int(i) for i in self.g.InputsAsNumpy()]
        pre = []
        for i in graph_inputs:
            shape: list[int | str] = list(self.shape(i))
            if self.dynamic_batch:
                shape[0] = "batch"
            name = self.tensor(i).Name().decode()
            inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
            if len(shape) == 4:
                pre.append(helper.make_node("Transpose", [name], [name + "__nchw"], perm=list(_TO_NCHW)))
                self.values[i], self.values[("nhwc", i)] = name + "__nchw", name
            else:
                self.values[i] = name
        self.out.nodes[:0] = pre
        for i in [int(i) for i in self.g.OutputsAsNumpy()]:
            shape = list(self.shape(i))
            if self.dynamic_batch:
                shape[0] = "batch"
            name = self.tensor(i).Name().decode()
            self.out.nodes.append(helper.make_node("Identity", [self.value(i, layout="nhwc")], [name]))
            outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
        graph = helper.make_graph(self.out.nodes, "tflite_converted", inputs, outputs, self.out.initializers)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", _OPSET)],
                                  producer_name="sportspose.tflite_to_onnx")
        model.ir_version = 8
        return model

    def run(self) -> "onnx.ModelProto":
        # Graph inputs are named before the operators refer to them.
        tfl_inputs = [int(i) for i in self.g.InputsAsNumpy()]
        for i in tfl_inputs:
            name = self.tensor(i).Name().decode()
            self.values[i] = name + "__nchw" if len(self.shape(i)) == 4 else name
        return self.convert()


def convert_tflite(path_or_bytes: StrPath | bytes | bytearray, *, dynamic_batch: bool = False) -> "onnx.ModelProto":
    """Convert a .tflite model to an ``onnx.ModelProto``.

    Parameters
    ----------
    path_or_bytes : str, Path or bytes
    dynamic_batch : bool
        Make axis 0 of inputs and outputs symbolic ("batch") so that several
        images run in one call.

    Returns
    -------
    onnx.ModelProto
        Inputs and outputs keep the TFLite names, shapes and layout (NHWC).
    """
    buf = path_or_bytes if isinstance(path_or_bytes, (bytes, bytearray)) else Path(path_or_bytes).read_bytes()
    model = _Converter(bytes(buf), dynamic_batch=dynamic_batch).run()
    import onnx
    onnx.checker.check_model(model)
    return model


def cache_dir() -> Path:
    """Where converted models are kept: ``$SPORTSPOSE_CACHE`` or ``~/.cache/sportspose``."""
    env = os.environ.get("SPORTSPOSE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sportspose"


def converter_fingerprint() -> str:
    """SHA-256 (hex) of this converter's own source: any edit to it makes earlier conversions stale."""
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


def prune_outputs(model: "onnx.ModelProto", outputs: Sequence[str]) -> "onnx.ModelProto":
    """The sub-graph of ``model`` that computes only ``outputs`` (names of graph outputs).

    onnxruntime runs every node of a graph whatever outputs are fetched; BlazePose's
    landmark model spends more than half its time on the segmentation mask and the
    world landmarks, which detection never reads.
    """
    from onnx import utils
    have = [o.name for o in model.graph.output]
    missing = [o for o in outputs if o not in have]
    if missing:
        raise InputError(f"model has no output(s) {', '.join(missing)}; its outputs are {', '.join(have)}")
    inputs = [i.name for i in model.graph.input]
    return utils.Extractor(model).extract_model(inputs, list(outputs))


def converted_onnx(tflite_path: StrPath, *, dynamic_batch: bool = True, cache: StrPath | None = None,
                   outputs: Sequence[str] | None = None) -> Path:
    """Path of the ONNX conversion of ``tflite_path``, converting at first use.

    The file is keyed by the SHA-256 of the .tflite bytes, the converter
    options and :func:`converter_fingerprint` (so a changed converter converts
    again, with no version number to keep by hand), written atomically, and
    reused on later runs. ``outputs``: keep only the nodes these graph outputs
    need (:func:`prune_outputs`); default every output.
    """
    data = Path(tflite_path).read_bytes()
    options = f"|dynamic_batch={dynamic_batch}|converter={converter_fingerprint()}"
    if outputs is not None:
        options += f"|outputs={','.join(outputs)}"
    key = hashlib.sha256(data + options.encode()).hexdigest()[:16]
    target = Path(cache if cache is not None else cache_dir()) / f"{Path(tflite_path).stem}-{key}.onnx"
    if not target.is_file():
        model = convert_tflite(data, dynamic_batch=dynamic_batch)
        if outputs is not None:
            model = prune_outputs(model, outputs)
        with atomic_path(target) as tmp:
            tmp.write_bytes(model.SerializeToString())
    return target
