"""Marker sets (markerset.toml, FORMATS.md): labels used, and fixed triplets per joint."""
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.skeleton import JOINT_INDEX
from sportspose.protocols.tomlfile import get_key, read_toml

# (M1, M2, M3) of paper Eq. (2): the origin marker, then the two that span the local frame.
Triplet = tuple[str, str, str]


@dataclass(frozen=True)
class MarkerSet:
    """Marker labels and the joint-to-marker triplets of paper Eq. (2).

    ``markers`` is None when every marker of the C3D file is to be used.
    ``triplets`` maps a COCO-17 joint name to (M1, M2, M3); joints absent from it
    get a triplet chosen automatically from the calibration trials.
    ``landmarks`` maps a marker label to where it sits (free text).
    """

    name: str
    markers: tuple[str, ...] | None = None
    triplets: MappingProxyType[str, Triplet] = field(default_factory=lambda: MappingProxyType({}))
    landmarks: MappingProxyType[str, str] = field(default_factory=lambda: MappingProxyType({}))
    source: Path | None = None


def load_markerset(path: StrPath) -> MarkerSet:
    """Read a markerset.toml; InputError names the file, the joint and the marker."""
    path = Path(path)
    data = read_toml(path, "marker set file")
    return _parse(data, path)


def default_markerset() -> MarkerSet:
    """The lab-default marker set shipped with sportspose (paper Fig. 8)."""
    ref = resources.files("sportspose.protocols") / "data" / "markerset_default.toml"
    with resources.as_file(ref) as path:
        return load_markerset(path)


def _parse(data: dict[str, Any], source: StrPath) -> MarkerSet:
    name = get_key(data, "name", str, source=source, default=Path(source).stem)
    markers = get_key(data, "markers", list, source=source, default=None)
    if markers is not None:
        bad = [m for m in markers if not isinstance(m, str)]
        if bad:
            raise InputError(f"{source}: 'markers' must be strings, got {bad[:3]}")
        dup = sorted({m for m in markers if markers.count(m) > 1})
        if dup:
            raise InputError(f"{source}: 'markers' lists {', '.join(dup)} more than once")
        markers = tuple(markers)
    triplets: dict[str, Triplet] = {}
    for joint, triplet in get_key(data, "triplets", dict, source=source, default={}).items():
        if joint not in JOINT_INDEX:
            raise InputError(f"{source}: triplets.{joint} is not a COCO-17 joint; expected one of {', '.join(JOINT_INDEX)}")
        if not (isinstance(triplet, list) and len(triplet) == 3 and all(isinstance(m, str) for m in triplet)):
            raise InputError(f"{source}: triplets.{joint} is {triplet!r} but expected three marker labels [M1, M2, M3]")
        if len(set(triplet)) != 3:
            raise InputError(f"{source}: triplets.{joint} repeats a marker: {triplet}")
        if markers is not None:
            unknown = [m for m in triplet if m not in markers]
            if unknown:
                raise InputError(f"{source}: triplets.{joint} uses {', '.join(unknown)}, not in 'markers'")
        triplets[joint] = (triplet[0], triplet[1], triplet[2])
    landmarks = get_key(data, "landmarks", dict, source=source, default={})
    return MarkerSet(name=name, markers=markers, triplets=MappingProxyType(triplets),
                     landmarks=MappingProxyType({str(k): str(v) for k, v in landmarks.items()}), source=Path(source))
