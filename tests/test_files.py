"""qtg_runtime.files: atomic writes, and .npz files read without trusting them (issue 14, items 4 and 11)."""

import io
import json
import os
import tracemalloc
import zipfile

import numpy as np
import pytest
from hypothesis import given, strategies as st
from numpy.lib import format as npy_format

import qtg_runtime
from qtg_runtime import bvh, files
from qtg_runtime import model as rm


def npz_bytes(**arrays):
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def add_zero_entry(path, name, dtype, count):
    """Append entry ``name`` holding ``count`` zeros of ``dtype``, streamed (only the
    compressed bytes reach the disk: 256 MB of zeros are about 1 MB)."""
    header = io.BytesIO()
    npy_format.write_array_header_1_0(header, {"descr": npy_format.dtype_to_descr(np.dtype(dtype)),
                                               "fortran_order": False, "shape": (count,)})
    chunk = bytes(1 << 20)
    left = count * np.dtype(dtype).itemsize
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open(name + ".npy", "w", force_zip64=True) as f:
            f.write(header.getvalue())
            while left:
                n = min(left, len(chunk))
                f.write(chunk[:n])
                left -= n


def data_offset(path, name):
    """Offset in ``path`` of the first (compressed) byte of entry ``name``: after its
    local header (30 bytes, the name and the local extra field, whose lengths it holds)."""
    with zipfile.ZipFile(path) as z:
        offset = z.getinfo(name).header_offset
    header = open(path, "rb").read()[offset:offset + 30]
    return offset + 30 + int.from_bytes(header[26:28], "little") + int.from_bytes(header[28:30], "little")


def peak_bytes(fn):
    """Peak traced memory (numpy's allocations included) while ``fn()`` runs; returns (peak, exception)."""
    tracemalloc.start()
    try:
        fn()
        error = None
    except Exception as e:  # noqa: BLE001 - the caller checks what it was
        error = e
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, error


def test_atomic_write_bytes_is_also_bvh_atomic_write_bytes(tmp_path):
    assert bvh.atomic_write_bytes is files.atomic_write_bytes
    files.atomic_write_bytes(tmp_path / "a.bin", b"one")
    files.atomic_write_bytes(tmp_path / "a.bin", b"two")
    assert (tmp_path / "a.bin").read_bytes() == b"two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]
    umask = os.umask(0o22)
    os.umask(umask)
    assert (tmp_path / "a.bin").stat().st_mode & 0o777 == 0o666 & ~umask


def test_read_npz_round_trip_of_every_plain_dtype(tmp_path):
    arrays = dict(f4=np.arange(6, dtype=np.float32).reshape(2, 3), big=np.arange(3, dtype=">f8"),
                  i8=np.array(7), u=np.array(["ab", "cde"]), fortran=np.asfortranarray(np.arange(6.0).reshape(2, 3)),
                  empty=np.zeros((0, 4)), b=np.array([True, False]))
    path = tmp_path / "a.npz"
    path.write_bytes(npz_bytes(**arrays))
    out = files.read_npz(path)
    assert sorted(out) == sorted(arrays)
    for k, a in arrays.items():
        assert out[k].dtype == a.dtype and out[k].shape == a.shape, k
        np.testing.assert_array_equal(out[k], a)
    out["f4"][0, 0] = 5.0  # writable, as np.load's arrays are


def test_read_npz_checks_names_shapes_and_dtypes(tmp_path):
    path = tmp_path / "a.npz"
    path.write_bytes(npz_bytes(a=np.zeros((2, 3), np.float32), b=np.zeros(4)))
    E = files.Entry
    assert files.read_npz(path, {"a": E((2, None), np.float32), "b": None})["b"].shape == (4,)
    with pytest.raises(ValueError, match=r"a\.npz: missing entries \['c'\]"):
        files.read_npz(path, {"a": None, "b": None, "c": None})
    with pytest.raises(ValueError, match=r"a\.npz: unexpected entries \['b'\]"):
        files.read_npz(path, {"a": None})
    assert list(files.read_npz(path, {"a": None}, extra="ignore")) == ["a"]
    with pytest.raises(ValueError, match=r"a\.npz: entry 'a': expected float32 shape \(2, 4\), got float32 shape \(2, 3\)"):
        files.read_npz(path, {"a": E((2, 4), np.float32), "b": None})
    with pytest.raises(ValueError, match=r"entry 'b': expected float32, got float64"):
        files.read_npz(path, {"a": None, "b": E(dtype=np.float32)})
    with pytest.raises(ValueError, match=r"entry 'b': expected dtype kind U"):
        files.read_npz(path, {"a": None, "b": E(kinds="U")})


def test_object_arrays_are_refused_without_unpickling(tmp_path):
    path = tmp_path / "pickle.npz"
    np.savez(path, meta=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match=r"pickle\.npz: entry 'meta': dtype object holds Python objects"):
        files.read_npz(path)


def test_non_array_entries_are_refused(tmp_path):
    path = tmp_path / "zip.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match=r"zip\.npz: not a \.npz file of arrays: entry 'readme\.txt'"):
        files.read_npz(path)


def test_paths_that_are_not_files_keep_their_own_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        files.read_npz(tmp_path / "missing.npz")
    with pytest.raises(IsADirectoryError, match="folder"):
        files.read_npz(tmp_path)


def test_declared_size_is_refused_before_allocation(tmp_path):
    """Item 11 in small: an entry whose header declares 64 MB, read with a 1 MB bound,
    is refused and nothing near its size is allocated."""
    path = tmp_path / "big.npz"
    path.write_bytes(npz_bytes(small=np.zeros(3)))
    add_zero_entry(path, "big", np.float64, 8 << 20)
    peak, error = peak_bytes(lambda: files.read_npz(path, max_bytes=1 << 20))
    assert isinstance(error, ValueError) and "big.npz" in str(error) and "more than the 1048576" in str(error), error
    assert peak < 4 << 20, peak


def test_model_file_with_a_huge_extra_array_is_refused_unread(tmp_path):
    """Item 11: the shipped model plus a 256 MB extra array (the file grows by ~1 MB):
    load_model refuses it by name, and allocates far less than the array."""
    path = tmp_path / "extra.npz"
    path.write_bytes(open(rm.default_path(), "rb").read())
    add_zero_entry(path, "extra", np.float32, 64 << 20)
    assert os.path.getsize(path) < 4 << 20
    peak, error = peak_bytes(lambda: rm.load_model(path))
    assert isinstance(error, ValueError), error
    assert str(path) in str(error) and "unexpected arrays ['extra']" in str(error), error
    assert peak < 32 << 20, peak


def test_model_weight_declared_larger_than_its_shape_is_refused_unread(tmp_path):
    """A weight whose header declares another (huge) shape: refused from its header."""
    model = qtg_runtime.load_model()
    path = tmp_path / "shape.npz"
    with zipfile.ZipFile(rm.default_path()) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != "out.bias.npy":
                dst.writestr(info.filename, src.read(info))
    add_zero_entry(path, "out.bias", np.float32, 64 << 20)
    peak, error = peak_bytes(lambda: rm.load_model(path))
    assert isinstance(error, ValueError) and "'out.bias' has shape (67108864,)" in str(error), error
    assert str(path) in str(error)
    assert peak < 32 << 20, peak
    assert model.weights["out.bias"].shape == (model.config["latent"],)


MODEL_BYTES = open(rm.default_path(), "rb").read()


@given(cut=st.integers(0, len(MODEL_BYTES) - 1))
def test_truncated_model_file_is_a_value_error_naming_it(tmp_path_factory, cut):
    """Item 4: a model file cut anywhere."""
    path = tmp_path_factory.mktemp("cut") / "cut.npz"
    path.write_bytes(MODEL_BYTES[:cut])
    with pytest.raises(ValueError, match="cut.npz"):
        rm.load_model(path)


@given(flips=st.lists(st.tuples(st.integers(0, len(MODEL_BYTES) - 1), st.integers(0, 7)), min_size=1, max_size=4))
def test_byte_flipped_model_file_loads_identically_or_is_a_value_error(tmp_path_factory, flips):
    """Item 4: flipped bits anywhere: either a ValueError naming the file, or (a flip in
    a byte nothing reads, e.g. a timestamp) the very same model."""
    data = bytearray(MODEL_BYTES)
    for i, bit in flips:
        data[i] ^= 1 << bit
    path = tmp_path_factory.mktemp("flip") / "flip.npz"
    path.write_bytes(bytes(data))
    try:
        weights, meta = rm.read(path)
    except ValueError as e:
        assert str(path) in str(e)
        return
    ref, ref_meta = rm.read(rm.default_path())
    assert meta == ref_meta and all(np.array_equal(weights[k], ref[k]) for k in ref)


def test_damaged_model_file_in_the_documented_cases(tmp_path):
    """The cases named in the issue: zipfile.BadZipFile and zlib.error before the fix."""
    cut = tmp_path / "cut.npz"
    cut.write_bytes(MODEL_BYTES[: len(MODEL_BYTES) // 2])
    with pytest.raises(ValueError, match=r"cut\.npz: not a QTG weight file \(\.npz\)"):
        qtg_runtime.load_model(cut)
    start = data_offset(rm.default_path(), "gru.weight_hh.npy")
    flipped = bytearray(MODEL_BYTES)
    for k in range(start + 100, start + 140):  # inside the deflate stream of one weight
        flipped[k] ^= 0xFF
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"flipped\.npz: not a QTG weight file \(\.npz\): entry 'gru\.weight_hh'"):
        qtg_runtime.load_model(bad)


def test_meta_that_nests_too_deep_is_a_value_error(tmp_path):
    path = tmp_path / "deep.npz"
    path.write_bytes(npz_bytes(meta=np.array("[" * 100000)))
    with pytest.raises(ValueError, match=r"deep\.npz: the 'meta' entry is not JSON"):
        rm.read(path)


def test_damaged_dataset_cache_is_a_value_error_naming_it(tmp_path, sample_cache):
    from qtg_export import dataset

    data = sample_cache.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(ValueError, match=r"cut\.npz: not a QTG dataset cache"):
        dataset.load(cut)
    start = data_offset(sample_cache, "rot.npy")
    flipped = bytearray(data)
    flipped[start] = 0xFF  # deflate block type 3, which does not exist: a zlib.error before the fix
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"flipped\.npz: not a QTG dataset cache"):
        dataset.load(bad)
    assert json.loads(str(dataset.load(sample_cache).data["config"]))["transition"] == 30


def test_atomic_write_errors_name_the_path_not_the_temporary_file(tmp_path):
    """Item 10: an error named a temporary '.tmp-xxx' file; '--png afile/x.png' gave a traceback."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "folder").mkdir()
    cases = [(tmp_path / "afile" / "x.png", NotADirectoryError, "is a file, not a folder"),
             (tmp_path / "missing" / "x.npz", FileNotFoundError, "no folder"),
             (tmp_path / "folder", IsADirectoryError, "is a folder")]
    for path, error, words in cases:
        with pytest.raises(error) as info:
            files.atomic_write_bytes(path, b"data")
        assert str(info.value).startswith(f"{path}: ") and words in str(info.value), str(info.value)
        assert ".tmp-" not in str(info.value)
    os.chmod(tmp_path / "folder", 0o500)
    try:
        if os.access(tmp_path / "folder", os.W_OK):  # root writes anywhere
            return
        with pytest.raises(PermissionError, match=r"folder/x\.bin: cannot write a file in"):
            files.atomic_write_bytes(tmp_path / "folder" / "x.bin", b"data")
    finally:
        os.chmod(tmp_path / "folder", 0o700)
