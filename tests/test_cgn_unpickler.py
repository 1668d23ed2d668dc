"""The restricted torch-checkpoint unpickler: known arrays from hand-built checkpoints; refusals.

``write_torch_zip`` writes the torch zip layout (``<name>/data.pkl`` + ``<name>/data/<key>``)
without torch: fake ``torch`` / ``torch._utils`` modules live in sys.modules only while it runs.
"""

from __future__ import annotations

import collections
import contextlib
import io
import os
import pickle
import sys
import types
import zipfile

import numpy as np
import pytest

from gsj.errors import GsjError
from gsj.estimators.contact_graspnet.unpickler import load_torch_zip, state_dict_arrays

_NAMES = {np.dtype("float32"): "FloatStorage", np.dtype("float64"): "DoubleStorage",
          np.dtype("int64"): "LongStorage", np.dtype("int32"): "IntStorage", np.dtype("uint8"): "ByteStorage",
          np.dtype("float16"): "HalfStorage", np.dtype("bool"): "BoolStorage"}


@contextlib.contextmanager
def fake_torch():
    """sys.modules['torch'] / ['torch._utils'] with the storage classes and rebuild function."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")
    for name in _NAMES.values():
        cls = type(name, (), {})
        cls.__module__, cls.__qualname__ = "torch", name
        setattr(torch, name, cls)

    def _rebuild_tensor_v2(*args):  # never called by the writer
        raise AssertionError

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    torch._utils = utils
    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    sys.modules["torch"], sys.modules["torch._utils"] = torch, utils
    try:
        yield torch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


class _Storage:
    def __init__(self, key, flat):
        self.key, self.flat = key, flat


class _Tensor:
    def __init__(self, storage, offset, size, stride):
        self.args = (storage, offset, tuple(size), tuple(stride), False, collections.OrderedDict())

    def __reduce__(self):
        return sys.modules["torch._utils"]._rebuild_tensor_v2, self.args


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            stype = getattr(sys.modules["torch"], _NAMES[obj.flat.dtype])
            return ("storage", stype, obj.key, "cpu", int(obj.flat.size))
        return None


def write_torch_zip(obj_builder, *, prefix="archive", extra_members=None) -> bytes:
    """Bytes of a torch zip checkpoint. obj_builder(tensor) -> the object to save, where
    tensor(array) (or tensor(storage_array, offset, size, stride, key)) makes a tensor."""
    storages: dict[str, np.ndarray] = {}

    def tensor(arr, offset=None, size=None, stride=None, key=None):
        arr = np.asarray(arr)
        if offset is None:  # a contiguous tensor with its own storage
            key = key or str(len(storages))
            flat = np.ascontiguousarray(arr).reshape(-1)
            st = tuple(int(np.prod(arr.shape[i + 1:])) for i in range(arr.ndim))
            storages[key] = flat
            return _Tensor(_Storage(key, flat), 0, arr.shape, st)
        storages[key] = arr.reshape(-1)
        return _Tensor(_Storage(key, storages[key]), offset, size, stride)

    with fake_torch():
        obj = obj_builder(tensor)
        buf = io.BytesIO()
        _Pickler(buf, protocol=2).dump(obj)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr(f"{prefix}/data.pkl", buf.getvalue())
        for key, flat in storages.items():
            zf.writestr(f"{prefix}/data/{key}", flat.astype(flat.dtype.newbyteorder("<")).tobytes())
        zf.writestr(f"{prefix}/version", "3\n")
        for name, data in (extra_members or {}).items():
            zf.writestr(name, data)
    return out.getvalue()


def test_hand_built_checkpoint_loads_to_the_right_arrays():
    w = np.arange(12, dtype=np.float32).reshape(3, 4) / 7
    shared = np.arange(10, dtype=np.float64)

    def build(tensor):
        sd = collections.OrderedDict()
        sd["lin.weight"] = tensor(w)
        sd["lin.bias"] = tensor(np.array([1.5, -2.0, 3.25], np.float32))
        sd["bn.num_batches_tracked"] = tensor(np.array(42, np.int64))
        # A transposed (non-contiguous) view with an offset into a shared storage ...
        sd["view_t"] = tensor(shared, 1, (3, 2), (1, 3), key="s")
        # ... and a second tensor on the same storage.
        sd["view_tail"] = tensor(shared, 7, (3,), (1,), key="s")
        sd["mask"] = tensor(np.array([True, False, True]))
        return {"state_dict": sd, "epoch": 7, "meta": ("x", 1.5, [1, 2])}

    obj = load_torch_zip(write_torch_zip(build))
    assert obj["epoch"] == 7 and obj["meta"] == ("x", 1.5, [1, 2])
    sd = state_dict_arrays(obj)
    assert list(sd) == ["lin.weight", "lin.bias", "bn.num_batches_tracked", "view_t", "view_tail", "mask"]
    np.testing.assert_array_equal(sd["lin.weight"], w)
    assert sd["lin.weight"].dtype == np.float32
    np.testing.assert_array_equal(sd["lin.bias"], [1.5, -2.0, 3.25])
    assert sd["bn.num_batches_tracked"].shape == () and int(sd["bn.num_batches_tracked"]) == 42
    # element (i, j) = storage[1 + i + 3 j]
    np.testing.assert_array_equal(sd["view_t"], [[1, 4], [2, 5], [3, 6]])
    np.testing.assert_array_equal(sd["view_tail"], [7, 8, 9])
    np.testing.assert_array_equal(sd["mask"], [True, False, True])


class _Evil:
    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return self.func, (self.arg,)


@pytest.mark.parametrize("func", [os.system, eval, getattr, __import__, zipfile.ZipFile])
def test_any_other_global_is_refused_before_it_runs(tmp_path, func):
    marker = tmp_path / "pwned"
    payload = {"state_dict": collections.OrderedDict(), "x": _Evil(func, f"touch {marker}")}
    data = pickle.dumps(payload, protocol=2)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("archive/data.pkl", data)
    with pytest.raises(GsjError, match="refusing to load"):
        load_torch_zip(out.getvalue(), name="evil.pth")
    assert not marker.exists()


def test_refused_global_is_named_in_the_message():
    data = pickle.dumps(_Evil(os.system, "true"), protocol=2)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("m/data.pkl", data)
    with pytest.raises(GsjError, match=r"evil\.pth.*(posix|os)\.system"):
        load_torch_zip(out.getvalue(), name="evil.pth")


def test_view_past_its_storage_is_refused():
    def build(tensor):
        return {"t": tensor(np.zeros(4, np.float32), 2, (3,), (1,), key="k")}
    with pytest.raises(GsjError, match="past its storage"):
        load_torch_zip(write_torch_zip(build))


def test_missing_storage_and_non_zip_are_errors():
    def build(tensor):
        return {"t": tensor(np.zeros(4, np.float32))}
    data = write_torch_zip(build)
    zin = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("archive/data.pkl", zin.read("archive/data.pkl"))
    with pytest.raises(GsjError, match="not in the archive"):
        load_torch_zip(out.getvalue())
    with pytest.raises(GsjError, match="not a zip-format"):
        load_torch_zip(b"\x80\x02legacy torch pickle")


def test_pickle_cannot_modify_the_allowed_globals():
    # GLOBAL torch.FloatStorage, then BUILD {'dtype': ...} onto it: must fail, and not stick.
    data = (b"\x80\x02ctorch\nFloatStorage\n" + b"N}q\x00X\x05\x00\x00\x00dtypeq\x01X\x01\x00\x00\x00Oq\x02s\x86q\x03b.")
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("a/data.pkl", data)
    with pytest.raises(GsjError):
        load_torch_zip(out.getvalue())
    from gsj.estimators.contact_graspnet.unpickler import ALLOWED_GLOBALS
    assert ALLOWED_GLOBALS[("torch", "FloatStorage")].dtype == np.dtype("<f4")


# ---- memory bounds: every view inside its storage, every load under max_bytes ---------------

def _crafted(view_args) -> bytes:
    """A checkpoint {'state_dict': {'evil': tensor(*view_args)}}."""
    def build(tensor):
        return {"state_dict": collections.OrderedDict(evil=tensor(*view_args))}
    return write_torch_zip(build)


def _pickle_bytes(data: bytes) -> int:
    return zipfile.ZipFile(io.BytesIO(data)).getinfo("archive/data.pkl").file_size


def _one(view_args, **load_kw):
    """The 'evil' array of _crafted(view_args), or the GsjError."""
    return state_dict_arrays(load_torch_zip(_crafted(view_args), name="crafted.pth", **load_kw))["evil"]


def test_stride0_view_of_huge_size_is_refused_before_allocating():
    # 10**6 x 10**6 float32 from ONE stored element: the extent check passes (it reads element 0
    # only), the copy would be 4 TB.
    with pytest.raises(GsjError, match=r"crafted\.pth: tensor \['state_dict'\]\['evil'\].*"
                                       r"size \(1000000, 1000000\), stride \(0, 0\).*over the limit"):
        _one((np.array([1.5], np.float32), 0, (10 ** 6, 10 ** 6), (0, 0), "k"))


def test_stride0_view_under_the_limit_is_materialised():
    # element (i, j) = storage[2 + 0 * i + j]: each row repeats storage[2:5]
    got = _one((np.arange(6, dtype=np.float64), 2, (4, 3), (0, 1), "k"))
    np.testing.assert_array_equal(got, np.tile([2.0, 3.0, 4.0], (4, 1)))
    assert got.flags.owndata and got.flags.writeable
    # a 1000-byte view of an 8-byte storage: the load holds pickle + 8 + 1000 bytes
    data = _crafted((np.array([7.0]), 0, (125,), (0,), "k"))
    limit = _pickle_bytes(data) + 8 + 1000
    np.testing.assert_array_equal(state_dict_arrays(load_torch_zip(data, max_bytes=limit))["evil"], np.full(125, 7.0))
    with pytest.raises(GsjError, match=rf"needs 1000 bytes, over the limit of {limit - 1} bytes"):
        load_torch_zip(data, max_bytes=limit - 1)


def test_negative_stride_and_offset_are_refused():
    with pytest.raises(GsjError, match=r"\['evil'\].*stride \(-1,\).*negative"):
        _one((np.arange(4, dtype=np.float32), 3, (3,), (-1,), "k"))
    with pytest.raises(GsjError, match=r"\['evil'\].*offset -1.*negative"):
        _one((np.arange(4, dtype=np.float32), -1, (2,), (1,), "k"))


def test_offset_beyond_the_storage_is_refused():
    with pytest.raises(GsjError, match=r"\['evil'\].*offset 10\) on storage 'k' reads element 10, "
                                       r"past its storage of 4 elements"):
        _one((np.arange(4, dtype=np.float32), 10, (1,), (1,), "k"))
    # the last element of a strided view: 1 + 1 * 2 + 2 * 1 = 5 >= 5
    with pytest.raises(GsjError, match="reads element 5, past its storage of 5"):
        _one((np.arange(5, dtype=np.float32), 1, (2, 3), (2, 1), "k"))
    np.testing.assert_array_equal(_one((np.arange(5, dtype=np.float32), 0, (2, 3), (2, 1), "k")),
                                  [[0, 1, 2], [2, 3, 4]])


def test_non_integer_view_fields_are_refused():
    with pytest.raises(GsjError, match=r"\['evil'\]: size, stride and offset must be integers"):
        _one((np.arange(4, dtype=np.float32), 0, (2.0,), (1,), "k"))


def test_total_over_the_limit_names_the_tensor_that_crosses_it():
    # four 400-byte tensors with their own storages: 4 x (400 storage + 400 copy) = 3200 bytes
    def build(tensor):
        return {"state_dict": collections.OrderedDict(
            (f"t{i}", tensor(np.zeros(100, np.float32))) for i in range(4))}
    data = write_torch_zip(build)
    pkl = _pickle_bytes(data)
    sd = state_dict_arrays(load_torch_zip(data, max_bytes=3200 + pkl))
    assert list(sd) == ["t0", "t1", "t2", "t3"] and all(v.shape == (100,) for v in sd.values())
    # storages are read while unpickling (1600 bytes), tensors are copied out after it, in order
    with pytest.raises(GsjError, match=r"tensor \['state_dict'\]\['t3'\].*needs 400 bytes, over the limit"):
        load_torch_zip(data, max_bytes=3200 + pkl - 1)
    with pytest.raises(GsjError, match=r"storage '3' needs 400 bytes, over the limit"):
        load_torch_zip(data, max_bytes=1600 + pkl - 1)


def test_a_tensor_saved_under_two_names_is_copied_once():
    def build(tensor):
        t = tensor(np.arange(3, dtype=np.int64))
        return {"a": t, "b": [t, (t,)]}
    obj = load_torch_zip(write_torch_zip(build))
    assert obj["b"][0] is obj["a"] and obj["b"][1][0] is obj["a"]
    np.testing.assert_array_equal(obj["a"], [0, 1, 2])
