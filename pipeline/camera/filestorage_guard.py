"""Bounds on an OpenCV YAML / XML / JSON file, checked on its text before ``cv2.FileStorage`` parses it.

OpenCV allocates what a file claims: ``rows: 1000000000`` in an
``!!opencv-matrix`` is an 8 TB allocation ("Insufficient memory") before any
data is read; brackets nested 100,000 deep overflow its recursive parser
(a ``SystemError`` out of the binding); binary bytes end in the same error; a
``.gz`` name makes it inflate the file first. :func:`check_filestorage`
refuses each of these from the raw text, naming the file and the line.
"""
import re

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, read_input_bytes

MAX_BYTES = 2**20            # a calibration of 16 cameras is a few kB
MAX_DEPTH = 16               # a camera file nests 3 deep (root, camera map, matrix)
MAX_DIMENSION = 10_000       # rows / cols / sizes of one matrix
MAX_ELEMENTS = 100_000       # elements of one matrix (K is 9, distortion at most 14)

# Keys as YAML (block or flow) and JSON write them: rows: 3, {rows: 3, ...}, "rows": 3.
_CLAIM_YAML = re.compile(r"""(?:^|[\s{,])["']?(rows|cols)["']?\s*:\s*([^\s,}#]+)""", re.M)
_CLAIM_XML = re.compile(r"<(rows|cols)>\s*([^<\s]*)\s*</\1>")
_SIZES = re.compile(r"""["']?sizes["']?\s*:\s*\[([^\]]*)\]|<sizes>([^<]*)</sizes>""")
_DT = re.compile(r"""(?:["']?\bdt["']?\s*:\s*["']?|<dt>\s*)([^"'\s<,}]+)""")
_TAG = re.compile(r"<(/?)([A-Za-z_][\w.:-]*)[^<>]*?(/?)>")


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def check_filestorage(path: StrPath, *, what: str = "OpenCV calibration file") -> None:
    """Raise InputError naming ``path`` unless OpenCV can parse it in bounded time and memory.

    Parameters
    ----------
    path : path
        A ``cv2.FileStorage`` file: YAML (``%YAML:1.0``), XML or JSON.

    Raises
    ------
    InputError
        Not a regular file, larger than :data:`MAX_BYTES`, compressed, not UTF-8
        text, nested deeper than :data:`MAX_DEPTH`, or a matrix that claims more
        than :data:`MAX_DIMENSION` rows, cols or sizes or :data:`MAX_ELEMENTS`
        elements.
    """
    if str(path).lower().endswith(".gz"):
        raise InputError(f"{path}: compressed; OpenCV would inflate it unbounded before parsing: give the "
                         "uncompressed .yml / .xml")
    raw = read_input_bytes(path, what, max_bytes=MAX_BYTES)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: byte 0x{raw[exc.start]:02x} at offset {exc.start} is not UTF-8 text; an OpenCV "
                         "YAML / XML file is text (this is binary or another encoding)") from None
    bad = re.search(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]", text)
    if bad:
        raise InputError(f"{path}: control byte 0x{ord(bad.group()):02x} on line {_line(text, bad.start())}; an "
                         "OpenCV YAML / XML file is text (this is binary)")
    _check_depth(text, path)
    _check_claims(text, path)


def _check_depth(text: str, path: StrPath) -> None:
    """Nesting of flow brackets, of XML elements and of YAML block indentation, each at most MAX_DEPTH."""
    def refuse(depth: int, pos: int) -> None:
        raise InputError(f"{path}: nested {depth} deep on line {_line(text, pos)}; a calibration file nests at "
                         f"most {MAX_DEPTH} deep")

    if text.lstrip().startswith("<"):
        depth = 0
        for m in _TAG.finditer(text):
            if m.group(2).startswith(("?", "!")):
                continue
            if m.group(1):
                depth -= 1
            elif not m.group(3):
                depth += 1
                if depth > MAX_DEPTH:
                    refuse(depth, m.start())
        return
    depth, quote = 0, ""
    for m in re.finditer(r"""[\[\]{}"'\n#]""", text):
        ch = m.group()
        if quote:
            if ch == quote or ch == "\n":
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            quote = "\n"                      # a comment runs to the end of the line
        elif ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                refuse(depth, m.start())
        elif ch in "]}":
            depth -= 1
    indents: list[int] = []
    pos = 0
    for line in text.splitlines(keepends=True):
        body = line.lstrip(" ")
        if body.strip() and not body.lstrip().startswith(("#", "%", "---", "...")):
            indent = len(line) - len(body) + (len(body) - len(body.lstrip("- ")) if body.startswith("-") else 0)
            while indents and indents[-1] >= indent:
                indents.pop()
            indents.append(indent)
            if len(indents) > MAX_DEPTH:
                refuse(len(indents), pos)
        pos += len(line)


def _check_claims(text: str, path: StrPath) -> None:
    """Each matrix's rows, cols, sizes and channels (``dt``), before OpenCV allocates them."""
    claims: dict[str, list[int]] = {"rows": [], "cols": []}
    for m in [*_CLAIM_YAML.finditer(text), *_CLAIM_XML.finditer(text)]:
        key, value = m.group(1), m.group(2).strip("\"'")
        if not re.fullmatch(r"[0-9]{1,9}", value) or not 0 < int(value) <= MAX_DIMENSION:
            raise InputError(f"{path}: line {_line(text, m.start())}: matrix {key} is {value!r} but expected an "
                             f"integer from 1 to {MAX_DIMENSION}")
        claims[key].append(int(value))
    channels = 1
    for m in _DT.finditer(text):
        count = re.match(r"[0-9]*", m.group(1)).group()       # type: ignore[union-attr]  # matches always
        if count and not 0 < int(count[:9]) <= 4:
            raise InputError(f"{path}: line {_line(text, m.start())}: dt {m.group(1)!r} claims {count} channels "
                             "but expected 1 to 4")
        channels = max(channels, int(count) if count else 1)
    for m in _SIZES.finditer(text):
        values = re.split(r"[\s,]+", (m.group(1) or m.group(2) or "").strip())
        product = 1
        for v in values:
            if not re.fullmatch(r"[0-9]{1,9}", v) or not 0 < int(v) <= MAX_DIMENSION:
                raise InputError(f"{path}: line {_line(text, m.start())}: matrix sizes holds {v!r} but expected "
                                 f"integers from 1 to {MAX_DIMENSION}")
            product *= int(v)
        if product * channels > MAX_ELEMENTS:
            raise InputError(f"{path}: line {_line(text, m.start())}: matrix sizes claim {product * channels:,} "
                             f"elements (at most {MAX_ELEMENTS:,})")
    if claims["rows"] and claims["cols"]:
        largest = max(claims["rows"]) * max(claims["cols"]) * channels
        if largest > MAX_ELEMENTS:
            raise InputError(f"{path}: a matrix claims {max(claims['rows'])} rows x {max(claims['cols'])} cols "
                             f"({largest:,} elements, at most {MAX_ELEMENTS:,})")
