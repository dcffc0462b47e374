"""``mirrorgen.io.hdf5.set_attrs`` writes a demo's attributes with HDF5's own calls; the file must
hold exactly what h5py's ``obj.attrs[k] = v`` would have written: the same names in the same
creation order, the same HDF5 types and dataspaces, and the same values read back."""
from __future__ import annotations

import h5py
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.io.hdf5 import set_attrs

_numbers = st.one_of(
    st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=False, width=64),
    st.integers(-2**31, 2**31 - 1).map(np.int32), st.integers(0, 2**64 - 1).map(np.uint64),
    st.floats(allow_nan=False, width=32).map(np.float32),
)
_arrays = st.sampled_from(["<f8", "<f4", "<i8", "<u1", ">f8"]).flatmap(
    lambda dt: st.lists(st.integers(0, 100), min_size=0, max_size=6).map(lambda v: np.array(v, dtype=dt)))
_values = st.one_of(st.text(max_size=40), _numbers, _arrays, st.booleans(), st.binary(max_size=8),
                    st.just(np.array([[1.5, 2.5], [3.5, 4.5]])), st.just("x" * 50_000))


def _described(obj: h5py.Group) -> list:
    out = []
    for name in obj.attrs:  # creation order (the group tracks it)
        aid = h5py.h5a.open(obj.id, name.encode())
        value = obj.attrs[name]
        out.append((name, aid.get_type(), aid.get_space().get_simple_extent_type(), aid.shape,
                    type(value).__name__, np.asarray(value).dtype.str, np.asarray(value).tolist()))
    return out


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=12), _values, max_size=6))
def test_set_attrs_writes_what_h5py_writes(tmp_path_factory, attrs):
    path = tmp_path_factory.mktemp("attrs") / "a.hdf5"
    with h5py.File(path, "w", track_order=True) as f:
        ours, theirs = f.create_group("ours", track_order=True), f.create_group("theirs", track_order=True)
        errors = []
        for write in (lambda: set_attrs(ours, attrs), lambda: [theirs.attrs.__setitem__(k, v) for k, v in attrs.items()]):
            try:
                write()
                errors.append(None)
            except Exception as exc:  # noqa: BLE001 - h5py's own refusal (a NUL in a string) must be ours too
                errors.append((type(exc), str(exc)))
        assert errors[0] == errors[1]
    with h5py.File(path, "r") as f:
        a, b = _described(f["ours"]), _described(f["theirs"])
    assert [x[0] for x in a] == [x[0] for x in b]  # h5py's names, in order (it cuts a name at a NUL)
    if errors[0] is None and not any("\0" in k for k in attrs):
        assert [x[0] for x in a] == list(attrs)
    for x, y in zip(a, b):
        assert x[1] == y[1], (x[0], x[1].dtype, y[1].dtype)  # H5Tequal: the same HDF5 type
        assert x[2:] == y[2:], (x, y)


def test_set_attrs_replaces_an_existing_attribute_as_h5py_does(tmp_path):
    with h5py.File(tmp_path / "a.hdf5", "w", track_order=True) as f:
        g = f.create_group("g", track_order=True)
        g.attrs["model_file"] = 3
        set_attrs(g, {"model_file": "<mujoco/>", "n": np.int64(7)})
        assert g.attrs["model_file"] == "<mujoco/>" and g.attrs["n"] == 7 and list(g.attrs) == ["model_file", "n"]
