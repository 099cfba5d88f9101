"""Point-cloud input and output: :class:`Cloud`, :func:`read_cloud`, :func:`write_cloud`.

Readers fail loudly. Open3D's legacy readers return an empty or zero-filled cloud with only a
log line for a truncated PLY, text in a float field, a malformed ``.xyz`` line or a binary PCD
of doubles, so every header is checked here and the vertex data is decoded with numpy
(vectorised for binary data). Open3D reads only what numpy cannot: LZF-compressed PCD, after
the same header checks. Every problem is an :class:`~csgfit.exceptions.InputFileError` (or
:class:`~csgfit.exceptions.EmptyCloudError` when there are no points) with a one-line message
naming the file, the line or byte count, and what was expected.

Formats: ``.ply`` (ascii, binary little / big endian; ``nx ny nz`` normals), ``.pcd`` (ascii,
binary, binary_compressed; ``normal_x ...`` normals), ``.xyz`` (x y z), ``.xyzn``
(x y z nx ny nz), ``.pts`` (optional point-count line, x y z ...), ``.npy`` ((N, 3) or (N, 6)); read only:
``.e57``, ``.las`` / ``.laz`` and scanned meshes (``.stl``, ``.obj``, ``.off``, ``.glb``, a ``.ply`` with faces),
:mod:`csgfit.exchange.scanner_formats`. Colour, intensity and other columns are read and ignored.
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._atomic import atomic_write, check_output_path
from ..exceptions import EmptyCloudError, InputFileError, InvalidCloudError, OutputError, ParameterError
from .validation import check_points_shape

__all__ = ["Cloud", "read_cloud", "write_cloud", "SUPPORTED_EXTENSIONS", "READ_EXTENSIONS"]

#: Formats of scanner software and scanned meshes (:mod:`csgfit.exchange.scanner_formats`): extension -> reader.
_SCANNER_READERS = {".e57": "read_e57", ".las": "read_las", ".laz": "read_las", ".stl": "read_mesh_samples",
                    ".obj": "read_mesh_samples", ".off": "read_mesh_samples", ".glb": "read_mesh_samples"}
#: Point files read and written here.
SUPPORTED_EXTENSIONS: tuple[str, ...] = (".ply", ".pcd", ".xyz", ".xyzn", ".pts", ".npy")
#: Everything :func:`read_cloud` reads.
READ_EXTENSIONS: tuple[str, ...] = (*SUPPORTED_EXTENSIONS, *_SCANNER_READERS)
#: A PLY or PCD header must end within this many bytes.
MAX_HEADER_BYTES = 1 << 20


@dataclass(frozen=True, eq=False, repr=False)
class Cloud:
    """A point cloud: coordinates, optional normals and where it came from.

    Shapes:
        points (N, 3) float64, normals (N, 3) float64 or None
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    source: str = "<array>"

    def __post_init__(self) -> None:
        points = check_points_shape(self.points, name=f"points of {self.source}")
        object.__setattr__(self, "points", points)
        if self.normals is not None:
            normals = check_points_shape(self.normals, name=f"normals of {self.source}")
            if normals.shape[0] != points.shape[0]:
                raise InvalidCloudError(f"{self.source} has {points.shape[0]} points but {normals.shape[0]} "
                                        f"normals; expected one normal per point")
            object.__setattr__(self, "normals", normals)

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def has_normals(self) -> bool:
        return self.normals is not None

    def __repr__(self) -> str:
        return f"Cloud({len(self)} points, normals={self.has_normals}, source={self.source!r})"


def read_cloud(src: Any, *, name: str | None = None) -> Cloud:
    """Read a point cloud from a file, an array, an Open3D cloud or a :class:`Cloud`.

    Parameters
    ----------
    src : str, PathLike, ndarray, open3d.geometry.PointCloud or Cloud
        A file with one of :data:`SUPPORTED_EXTENSIONS`, an (N, 3) array of points or an (N, 6)
        array of points and normals.
    name : str, optional
        Label stored as ``Cloud.source`` (default: the path, or ``"<array>"`` / ``"<open3d>"``).

    Returns
    -------
    Cloud
        With at least one point; coordinates are not checked further (see
        :func:`csgfit.exchange.validation.check_cloud`).

    Raises
    ------
    InputFileError
        Missing, unreadable, truncated or malformed file; unsupported extension.
    EmptyCloudError
        No points (empty file, header-only PLY, (0, 3) array).
    InvalidCloudError
        An array of the wrong shape or dtype.
    ParameterError
        ``src`` of an unsupported type.

    Shapes:
        (N, 3) or (N, 6) -> Cloud with points (N, 3) and normals (N, 3) or None
    """
    if isinstance(src, Cloud):
        cloud = src if name is None else Cloud(src.points, src.normals, name)
    elif isinstance(src, (str, os.PathLike)):
        cloud = _read_file(Path(src), name or os.fspath(src))
    elif hasattr(src, "points") and hasattr(src, "has_normals"):  # open3d, without importing it
        normals = np.array(src.normals) if src.has_normals() else None
        cloud = Cloud(np.array(src.points, dtype=np.float64), normals, name or "<open3d>")
    elif isinstance(src, (np.ndarray, list, tuple)) or hasattr(src, "__array__"):
        cloud = _cloud_from_table(np.asarray(src), name or "<array>")
    else:
        raise ParameterError(f"read_cloud expects a path, an (N, 3) or (N, 6) array, an open3d PointCloud "
                             f"or a Cloud; got {type(src).__name__}")
    if len(cloud) == 0:
        raise EmptyCloudError(f"{cloud.source} has no points; expected at least one")
    return cloud


def write_cloud(path: str | os.PathLike, cloud: Any, normals: Any = None, *, ascii: bool = False) -> Path:
    """Write a point cloud atomically; the format follows the extension.

    Parameters
    ----------
    path : str or PathLike
        Destination with one of :data:`SUPPORTED_EXTENSIONS`. ``.xyzn`` needs normals; ``.xyz``
        and ``.pts`` store points only.
    cloud : Cloud or array_like
        A :class:`Cloud`, (N, 3) points or (N, 6) points and normals.
    normals : array_like, optional
        (N, 3) normals; override the cloud's own.
    ascii : bool
        Text instead of binary for ``.ply`` and ``.pcd`` (values written with 17 significant digits).

    Returns
    -------
    Path
        The destination. PLY and PCD hold float64 (binary little endian by default).

    Raises
    ------
    OutputError
        Unsupported extension or unwritable destination.
    ParameterError
        ``.xyzn`` without normals.

    Shapes:
        points (N, 3), normals (N, 3) or None
    """
    c = cloud if isinstance(cloud, Cloud) else _cloud_from_table(np.asarray(cloud), "<array>")
    if normals is not None:
        c = Cloud(c.points, normals, c.source)
    check_output_path(path)  # a directory or a missing folder is the more basic mistake
    ext = Path(path).suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise OutputError(f"cannot write {os.fspath(path)!r}: unsupported extension {ext or '(none)'!r}; "
                          f"expected one of {', '.join(SUPPORTED_EXTENSIONS)}")
    if ext == ".xyzn" and c.normals is None:
        raise ParameterError(f"cannot write {os.fspath(path)!r}: .xyzn stores normals but none were given")
    table = c.points if c.normals is None or ext in (".xyz", ".pts") else np.hstack([c.points, c.normals])
    with atomic_write(path, "wb") as f:
        if ext == ".npy":
            np.save(f, table)
        elif ext in (".ply", ".pcd") and not ascii:
            f.write(_HEADERS[ext](table.shape[1], len(table), "binary").encode("ascii"))
            f.write(np.ascontiguousarray(table, dtype="<f8").tobytes())
        else:
            if ext in _HEADERS:
                f.write(_HEADERS[ext](table.shape[1], len(table), "ascii").encode("ascii"))
            elif ext == ".pts":
                f.write(f"{len(table)}\n".encode("ascii"))
            np.savetxt(f, table, fmt="%.17g")
    return Path(path)


# ---------------------------------------------------------------------------------------------
# files


_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_SIGNATURES = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"GIF8": "a GIF image",
               b"%PDF": "a PDF document", b"PK\x03\x04": "a ZIP archive", b"\x1f\x8b": "a gzip archive",
               b"\x93NUMPY": "a NumPy .npy file", b"ply": "a PLY file", b"solid": "an ASCII STL file",
               b"# .PCD": "a PCD file", b"VERSION": "a PCD file", b"<?xml": "an XML file"}


def _read_file(path: Path, source: str) -> Cloud:
    shown = repr(str(path))
    ext = path.suffix.lower()
    if not path.exists():
        raise InputFileError(f"input file {shown} does not exist")
    if path.is_dir():
        raise InputFileError(f"input {shown} is a directory; expected a point-cloud file")
    if ext not in READ_EXTENSIONS:
        raise InputFileError(f"{shown} has unsupported extension {ext or '(none)'!r}; "
                             f"expected one of {', '.join(READ_EXTENSIONS)}")
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                raise EmptyCloudError(f"input file {shown} is empty (0 bytes); expected a point cloud")
            if ext in _SCANNER_READERS:
                return Cloud(*_scanner_reader(ext)(path, shown), source=source)
            if ext == ".npy":
                return _read_npy(f, size, shown, source)
            head = f.read(MAX_HEADER_BYTES)
            if ext == ".ply":
                return _read_ply(f, head, size, shown, source, path=path)
            if ext == ".pcd":
                return _read_pcd(path, f, head, size, shown, source)
            text = (head + f.read()).decode("latin-1")
    except OSError as exc:
        raise InputFileError(f"cannot read input file {shown}: {exc.strerror or exc}") from None
    return _read_xyz(text, ext, shown, source)


def _read_npy(f, size: int, shown: str, source: str) -> Cloud:
    # Read the header first: np.load would try to allocate whatever shape a corrupt header claims.
    try:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(f)
    except (ValueError, EOFError, SyntaxError) as exc:
        raise InputFileError(f"{shown} is not a .npy array file ({exc}); expected an (N, 3) or (N, 6) float "
                             f"array saved with numpy.save") from None
    if dtype.hasobject:
        raise InputFileError(f"{shown} holds Python objects (dtype {dtype}); expected an (N, 3) or (N, 6) float array")
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if size - f.tell() < need:
        raise InputFileError(f"{shown} is truncated: its header declares a {shape} {dtype} array ({need} bytes) "
                             f"but {size - f.tell()} bytes follow")
    f.seek(0)
    return _cloud_from_table(np.load(f, allow_pickle=False), source)


def _cloud_from_table(arr: np.ndarray, source: str) -> Cloud:
    """(N, 3) points or (N, 6) points and normals."""
    if arr.ndim == 2 and arr.shape[1] == 6:
        return Cloud(arr[:, :3], arr[:, 3:], source)
    if not (arr.ndim == 2 and arr.shape[1] == 3):
        raise InvalidCloudError(f"{source} has shape {arr.shape}; expected (N, 3) points or (N, 6) points "
                                f"and normals")
    return Cloud(arr, None, source)


def _require_xyz(names, shown: str) -> None:
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise InputFileError(f"{shown} has no {'/'.join(missing)} coordinate; its fields are "
                             f"{' '.join(names) or '(none)'}")


def _cloud_from_columns(columns: Mapping[str, np.ndarray], source: str) -> Cloud:
    """Points from the ``x y z`` columns; normals when all three normal columns exist."""
    # a signalling NaN in a binary file raises numpy's "invalid value" warning as it is cast: it is read as NaN,
    # which the cloud's validation reports in one line
    with np.errstate(invalid="ignore"):
        points = np.column_stack([columns[c] for c in "xyz"]).astype(np.float64)
        normals = None
        for names in _NORMAL_NAMES:
            if all(n in columns for n in names):
                normals = np.column_stack([columns[n] for n in names]).astype(np.float64)
                break
    return Cloud(points, normals, source)


def _check_magic(head: bytes, magic: tuple[bytes, ...], kind: str, shown: str) -> None:
    if head.startswith(magic):
        return
    looks = next((what for sig, what in _SIGNATURES.items() if head.startswith(sig)), None)
    seen = f"it looks like {looks}" if looks else f"it starts with {head[:8]!r}"
    raise InputFileError(f"{shown} is not a {kind} file: {seen} (expected a {kind} header)")


def _split_lines(text: str) -> list[str]:
    """Lines of ``text``, without the empty piece after a final newline."""
    lines = text.split("\n")
    if lines and not lines[-1].strip():
        lines.pop()
    return lines


def _is_count(token: str) -> bool:
    """A non-negative decimal integer (``str.isdigit`` also accepts characters such as '²')."""
    return re.fullmatch(r"[0-9]+", token) is not None


def _parse_table(lines: list[str], first_line: int, names: list[str], shown: str, *,
                 exact: bool, comments: str | None) -> np.ndarray:
    """Parse whitespace-separated numbers, one record per line, into a float64 table.

    ``exact``: every line holds exactly ``len(names)`` values (PLY, PCD); otherwise every line holds
    the same number of values, at least ``len(names)`` (xyz files; blank and comment lines skipped).
    The fast path is :func:`numpy.loadtxt`; on failure the offending line is located for the message.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(lines, dtype=np.float64, comments=comments, ndmin=2)
    except ValueError:
        table = None
    rows = len(lines) if exact else None
    if table is not None and (rows is None or table.shape[0] == rows) and (
            table.shape[1] == len(names) if exact else table.shape[1] >= len(names)):
        return table
    raise _bad_line_error(lines, first_line, names, shown, exact=exact, comments=comments)


def _bad_line_error(lines, first_line, names, shown, *, exact, comments) -> InputFileError:
    """The error for the first line that breaks the table's rules (slow path: errors only)."""
    width = len(names) if exact else None
    for i, line in enumerate(lines):
        if comments and comments in line:
            line = line[: line.index(comments)]
        tokens = line.split()
        if not tokens and not exact:
            continue
        where = f"{shown} line {first_line + i}"
        if width is None:
            if len(tokens) < len(names):
                return InputFileError(f"{where} has {len(tokens)} values; expected at least {len(names)} "
                                      f"({' '.join(names)})")
            width = len(tokens)
        if len(tokens) != width:
            expected = f"{width} ({' '.join(names)})" if exact else f"{width} like the first data line"
            return InputFileError(f"{where} has {len(tokens)} values; expected {expected}")
        for j, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                field = names[j] if j < len(names) else f"column {j + 1}"
                return InputFileError(f"{where}: {field} value {tok[:40]!r} is not a number")
    return InputFileError(f"{shown} has unreadable numeric data; expected {len(names)} numbers per line")


# ---------------------------------------------------------------------------------------------
# PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _PlyElement:
    name: str
    count: int
    props: list[tuple[str, str | None]]  # (name, numpy code), code None for list properties


def _scanner_reader(ext: str):
    from . import scanner_formats

    return getattr(scanner_formats, _SCANNER_READERS[ext])


def _read_ply(f, head: bytes, size: int, shown: str, source: str, *, path: Path | None = None) -> Cloud:
    _check_magic(head, (b"ply\n", b"ply\r\n"), "PLY", shown)
    order, elements, data_start = _parse_ply_header(head, size, shown)
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise InputFileError(f"{shown} has no 'element vertex' in its header; expected a point cloud")
    face = next((e for e in elements if e.name == "face"), None)
    if path is not None and face is not None and vertex.count > 0 and face.count >= max(1, vertex.count // 2) \
            and not {"nx", "ny", "nz"} <= {n for n, _ in vertex.props}:
        # a triangle mesh (a scanned mesh has about twice as many faces as vertices), not a cloud with a stray
        # face: its surface is sampled, as for .stl / .obj
        return Cloud(*_scanner_reader(".stl")(path, shown), source=source)
    if vertex.count == 0:
        raise EmptyCloudError(f"{shown} declares 'element vertex 0'; expected at least one point")
    if size <= data_start:
        raise EmptyCloudError(f"{shown} has a PLY header (element vertex {vertex.count}) but no data after it")
    lists = [n for n, code in vertex.props if code is None]
    if lists:
        raise InputFileError(f"{shown} has list property {lists[0]!r} in element vertex; expected scalar properties")
    names = [n for n, _ in vertex.props]
    _require_xyz(names, shown)
    if len(set(names)) != len(names):
        raise InputFileError(f"{shown} repeats a vertex property name ({' '.join(names)})")
    before = elements[: elements.index(vertex)]
    if order is None:
        f.seek(data_start)
        lines, first = _split_lines(f.read().decode("latin-1")), head[:data_start].count(b"\n") + 1
        skip = sum(e.count for e in before)
        rows = lines[skip: skip + vertex.count]
        if len(rows) < vertex.count:
            raise InputFileError(f"{shown} declares element vertex {vertex.count} but has only {len(rows)} "
                                 f"vertex lines (ASCII PLY, from line {first + skip})")
        if vertex is elements[-1] and any(s.strip() for s in lines[skip + vertex.count:]):
            raise InputFileError(f"{shown} has data after its {vertex.count} declared vertices (line "
                                 f"{first + skip + vertex.count}); the element vertex count is wrong")
        table = _parse_table(rows, first + skip, names, shown, exact=True, comments=None)
        return _cloud_from_columns({n: table[:, i] for i, n in enumerate(names)}, source)
    offset = data_start
    for e in before:
        if any(code is None for _, code in e.props):
            raise InputFileError(f"{shown}: binary element {e.name!r} with list properties before element "
                                 f"vertex is not supported; expected vertex first")
        offset += e.count * np.dtype([(n, order + c) for n, c in e.props]).itemsize
    dtype = np.dtype([(n, order + c) for n, c in vertex.props])
    need = vertex.count * dtype.itemsize
    if size - offset < need:
        raise InputFileError(f"{shown} is truncated: element vertex {vertex.count} needs {need} bytes of binary "
                             f"data but only {max(size - offset, 0)} follow the header")
    f.seek(offset)
    records = np.frombuffer(f.read(need), dtype=dtype, count=vertex.count)
    return _cloud_from_columns({n: records[n] for n in names}, source)


def _parse_ply_header(head: bytes, size: int, shown: str) -> tuple[str | None, list[_PlyElement], int]:
    """(byte order or None for ascii, elements, offset of the first data byte)."""
    match = re.search(rb"\nend_header[ \t]*(\r?\n|$)", head)
    if match is None or (match.end() == len(head) and not match.group(1) and len(head) < size):
        raise InputFileError(f"{shown} has no 'end_header' line in its first {min(len(head), size)} bytes; "
                             f"expected a complete PLY header")
    order, elements = "", []
    for lineno, raw in enumerate(head[: match.start()].decode("latin-1").split("\n")[1:], start=2):
        tokens = raw.split()
        where = f"{shown} header line {lineno}"
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        key = tokens[0]
        if key == "format" and len(tokens) == 3 and tokens[1] in _PLY_FORMATS:
            order = _PLY_FORMATS[tokens[1]]
        elif key == "format":
            raise InputFileError(f"{where}: {raw.strip()[:60]!r}; expected 'format ascii|binary_little_endian|"
                                 f"binary_big_endian 1.0'")
        elif key == "element" and len(tokens) == 3 and _is_count(tokens[2]):
            elements.append(_PlyElement(tokens[1], int(tokens[2]), []))
        elif key == "property" and elements and _ply_property(tokens) is not None:
            elements[-1].props.append(_ply_property(tokens))
        else:
            raise InputFileError(f"{where} is {raw.strip()[:60]!r}; expected 'element NAME COUNT', "
                                 f"'property TYPE NAME' (TYPE char, uchar, short, ushort, int, uint, float, double, "
                                 f"int8 ... float64) or 'comment'")
    if order == "":
        raise InputFileError(f"{shown} has no 'format' line in its PLY header")
    return order, elements, match.end()


def _ply_property(tokens: list[str]) -> tuple[str, str | None] | None:
    if len(tokens) == 3 and tokens[1] in _PLY_TYPES:
        return tokens[2], _PLY_TYPES[tokens[1]]
    if len(tokens) == 5 and tokens[1] == "list" and tokens[2] in _PLY_TYPES and tokens[3] in _PLY_TYPES:
        return tokens[4], None
    return None


def _ply_header(ncols: int, n: int, data: str) -> str:
    fmt = "ascii" if data == "ascii" else "binary_little_endian"
    props = "".join(f"property double {name}\n" for name in ("x", "y", "z", *_NORMAL_NAMES[0])[:ncols])
    return f"ply\nformat {fmt} 1.0\ncomment written by csgfit\nelement vertex {n}\n{props}end_header\n"


# ---------------------------------------------------------------------------------------------
# PCD

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(path: Path, f, head: bytes, size: int, shown: str, source: str) -> Cloud:
    _check_magic(head, (b"#", b"VERSION", b"FIELDS"), "PCD", shown)
    dtype, npoints, data, data_start = _parse_pcd_header(head, shown)
    if npoints == 0:
        raise EmptyCloudError(f"{shown} declares POINTS 0; expected at least one point")
    if size <= data_start:
        raise EmptyCloudError(f"{shown} has a PCD header (POINTS {npoints}) but no data after it")
    _require_xyz(dtype.names, shown)
    need = npoints * dtype.itemsize
    f.seek(data_start)
    if data == "ascii":
        lines, first = _split_lines(f.read().decode("latin-1")), head[:data_start].count(b"\n") + 1
        if len(lines) < npoints:
            raise InputFileError(f"{shown} declares POINTS {npoints} but has only {len(lines)} data lines")
        columns = [n if not dtype[n].shape else f"{n}[{i}]" for n in dtype.names
                   for i in range(int(np.prod(dtype[n].shape)))]
        table = _parse_table(lines[:npoints], first, columns, shown, exact=True, comments=None)
        return _cloud_from_columns({n: table[:, i] for i, n in enumerate(columns)}, source)
    if data == "binary_compressed":
        sizes = np.frombuffer(f.read(8), dtype="<u4")
        if sizes.size < 2 or sizes[1] != need or sizes[0] > size - data_start - 8:
            raise InputFileError(f"{shown}: compressed PCD data sizes {sizes.tolist()} do not match POINTS {npoints} "
                                 f"x {dtype.itemsize} bytes in a {size}-byte file; the file is truncated or corrupt")
        return _read_pcd_compressed(path, npoints, shown, source)
    if size - data_start < need:
        raise InputFileError(f"{shown} is truncated: POINTS {npoints} needs {need} bytes of binary data but "
                             f"only {size - data_start} follow the header")
    records = np.frombuffer(f.read(need), dtype=dtype, count=npoints)
    return _cloud_from_columns({n: records[n] for n in dtype.names}, source)


def _parse_pcd_header(head: bytes, shown: str) -> tuple[np.dtype, int, str, int]:
    """(record dtype, point count, DATA kind, offset of the first data byte)."""
    keys: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in keys:
        end = head.find(b"\n", pos)
        if end < 0:
            raise InputFileError(f"{shown} has no 'DATA' line in its PCD header; expected a complete header")
        tokens = head[pos:end].decode("latin-1").split()
        pos = end + 1
        if tokens and not tokens[0].startswith("#"):
            keys[tokens[0].upper()] = tokens[1:]
    fields, sizes, types = keys.get("FIELDS", []), keys.get("SIZE", []), keys.get("TYPE", [])
    counts = keys.get("COUNT", ["1"] * len(fields))
    codes = [_PCD_TYPES.get((t.upper(), int(s)) if _is_count(s) else None) for t, s in zip(types, sizes)]
    if (not fields or not len(fields) == len(sizes) == len(types) == len(counts) or None in codes
            or not all(_is_count(c) and int(c) > 0 for c in counts)):
        raise InputFileError(f"{shown}: PCD header FIELDS {' '.join(fields)!r} / SIZE {' '.join(sizes)!r} / TYPE "
                             f"{' '.join(types)!r} / COUNT {' '.join(counts)!r}; expected one entry per field, "
                             f"types F 4|8, I or U 1|2|4|8 and counts >= 1")
    names = [f if fields.index(f) == i else f"{f}#{i}" for i, f in enumerate(fields)]  # '_' padding repeats
    dtype = np.dtype([(n, "<" + c) if k == "1" else (n, "<" + c, (int(k),)) for n, c, k in zip(names, codes, counts)])
    width, height, points = ((keys.get(k) or [""])[0] for k in ("WIDTH", "HEIGHT", "POINTS"))
    if not points and _is_count(width) and _is_count(height):
        points = str(int(width) * int(height))
    data = (keys["DATA"] or [""])[0].lower()
    if not _is_count(points) or data not in ("ascii", "binary", "binary_compressed"):
        raise InputFileError(f"{shown}: PCD header POINTS {points!r} / DATA {data!r}; expected a point "
                             f"count and DATA ascii, binary or binary_compressed")
    return dtype, int(points), data, pos


def _read_pcd_compressed(path: Path, npoints: int, shown: str, source: str) -> Cloud:
    import open3d as o3d  # heavy; only LZF-compressed PCD needs it

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path))
    points = pcd.point.positions.numpy() if "positions" in pcd.point else np.empty((0, 3))
    if points.shape[0] != npoints:
        raise InputFileError(f"{shown}: compressed PCD declares POINTS {npoints} but {points.shape[0]} could "
                             f"be decoded")
    normals = pcd.point.normals.numpy() if "normals" in pcd.point else None
    return Cloud(points.astype(np.float64), normals, source)


def _pcd_header(k: int, n: int, data: str) -> str:
    names = ("x", "y", "z", *_NORMAL_NAMES[1])[:k]
    return (f"# .PCD v0.7 - written by csgfit\nVERSION 0.7\nFIELDS {' '.join(names)}\nSIZE {' '.join(['8'] * k)}\n"
            f"TYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")


_HEADERS = {".ply": _ply_header, ".pcd": _pcd_header}

# ---------------------------------------------------------------------------------------------
# xyz / xyzn / pts


def _read_xyz(text: str, ext: str, shown: str, source: str) -> Cloud:
    lines, first = _split_lines(text), 1
    start = _first_data_line(lines)
    if start is None:
        raise EmptyCloudError(f"{shown} holds no data lines; expected one point per line (x y z)")
    declared = None
    if ext == ".pts" and _is_count(lines[start].strip()):  # Leica-style point count line
        declared = int(lines[start])
        lines, first = lines[start + 1:], start + 2
        if declared == 0 or _first_data_line(lines) is None:
            raise EmptyCloudError(f"{shown} declares {declared} points and holds no data lines")
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if ext == ".xyzn" else [])
    table = _parse_table(lines, first, names, shown, exact=False, comments="#")
    if declared is not None and declared != len(table):
        raise InputFileError(f"{shown} declares {declared} points on line {first - 1} but holds {len(table)}")
    normals = table[:, 3:6] if ext == ".xyzn" else None
    return Cloud(table[:, :3], normals, source)


def _first_data_line(lines: list[str]) -> int | None:
    """Index of the first line that is neither blank nor a ``#`` comment."""
    return next((i for i, line in enumerate(lines) if line.split("#", 1)[0].strip()), None)
