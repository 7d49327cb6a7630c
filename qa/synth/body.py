"""The synthetic subject: segments, joint centres, COCO keypoints, markers, body volume.

Every segment has its own frame. In the neutral pose (standing, arms hanging,
palms forward) all frames are parallel to the pelvis frame: x anterior, y to
the subject's left, z up. A segment's origin is its proximal joint centre
(pelvis: the mid-point of the hip joint centres; thorax: the lumbar joint;
head: the base of the neck). Lengths in mm.

Segment lengths scale from stature by the ratios of Drillis & Contini as
tabulated by Winter (Biomechanics and Motor Control of Human Movement, Fig.
4.1); hip joint centres follow Bell et al. (1990) from the pelvis width. Each
subject gets small seeded deviations from the ratios, as real people do.

Right-side geometry is the mirror image (y -> -y) of the left side.
"""
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.markerset import MarkerSet, default_markerset
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

SEGMENTS = ("pelvis", "thorax", "head",
            "l_upper_arm", "l_forearm", "r_upper_arm", "r_forearm",
            "l_thigh", "l_shank", "l_foot", "r_thigh", "r_shank", "r_foot")
SEGMENT_INDEX = {name: i for i, name in enumerate(SEGMENTS)}
# Parents precede children, so forward kinematics is one pass in this order.
PARENTS = (None, "pelvis", "thorax", "thorax", "l_upper_arm", "thorax", "r_upper_arm",
           "pelvis", "l_thigh", "l_shank", "pelvis", "r_thigh", "r_shank")

# Segments a keypoint belongs to (its own and the one distal to the joint): they
# hide it only when the line of sight runs through their core (see detector).
_OWN = {"nose": ("head",), "eye": ("head",), "ear": ("head",), "shoulder": ("upper_arm",),
        "elbow": ("upper_arm", "forearm"), "wrist": ("forearm",), "hip": ("pelvis", "thigh"),
        "knee": ("thigh", "shank"), "ankle": ("shank", "foot")}


def _own_segments() -> NDArray[np.bool_]:
    own = np.zeros((N_JOINTS, len(SEGMENTS)), dtype=bool)
    for j, name in enumerate(JOINT_NAMES):
        side, _, part = name.rpartition("_")
        for seg in _OWN[part]:
            full = seg if seg in SEGMENT_INDEX else f"{side[0]}_{seg}"
            own[j, SEGMENT_INDEX[full]] = True
    own.setflags(write=False)
    return own


# Stature ratios (Winter, after Drillis & Contini).
_RATIOS = {
    "hip_height": 0.530, "knee_height": 0.285, "ankle_height": 0.039, "shoulder_height": 0.818,
    "upper_arm": 0.186, "forearm": 0.146, "hand": 0.108, "foot_length": 0.152,
    "shoulder_width": 0.259, "hip_width": 0.191, "head_height": 0.130,
}

KEYPOINT_OWN_SEGMENTS = _own_segments()   # (17, n_segments) bool

# Soft-tissue artefact: markers over muscle mass move most (Leardini et al. 2005).
_SOFT_TISSUE_SCALE = {"LTHI": 2.0, "RTHI": 2.0, "LUPA": 1.8, "RUPA": 1.8, "LFRA": 1.3, "RFRA": 1.3,
                      "LTIB": 1.3, "RTIB": 1.3, "STRN": 1.2,
                      "HATF": 0.6, "HATL": 0.6, "HATR": 0.6,
                      "LHEE": 0.5, "RHEE": 0.5, "LTOE": 0.5, "RTOE": 0.5}


@dataclass(frozen=True, eq=False)
class Subject:
    """A synthetic subject: geometry in segment frames (mm).

    Attributes
    ----------
    name : str
    stature : float
        mm.
    lengths : mapping str -> float
        Segment lengths and widths, mm (``upper_arm``, ``thigh``, ...).
    segment_offsets : ndarray, shape (n_segments, 3)
        Origin of each segment in its parent's frame (pelvis: unused).
    keypoint_segments : ndarray of int, shape (17,)
        Segment carrying each COCO-17 keypoint.
    joint_centres_local : ndarray, shape (17, 3)
        Anatomical joint centre (or facial landmark) in its segment frame.
    keypoint_offsets : ndarray, shape (17, 3)
        Where a COCO-trained detector puts the keypoint relative to the
        anatomical centre, in the segment frame (paper Fig. 8: the detector's
        hips sit wider and higher than the hip joint centres, its shoulders on
        top of the shoulder, ...).
    marker_labels : tuple of str, length n_markers
    marker_segments : ndarray of int, shape (n_markers,)
    marker_local : ndarray, shape (n_markers, 3)
        Marker centres in their segment frames (on the skin or shoe, 7 mm
        above it for a 14 mm marker).
    soft_tissue_mm : ndarray, shape (n_markers,)
        RMS 3D soft-tissue displacement of each marker, mm.
    capsules : ndarray, shape (n_segments, 2, 3); capsule_radii : (n_segments,)
        Body volume for occlusion: a capsule (two end points in the segment
        frame and a radius) per segment.
    contact_local : ndarray, shape (4, 3); contact_segments : (4,)
        Sole points (left heel, left toe, right heel, right toe) in the foot
        frames, used to put the feet on the floor.
    face_normals_local : ndarray, shape (17, 3)
        Outward direction of facial keypoints in the head frame (zero for
        body joints): a face point facing away from a camera is hidden.
    """

    name: str
    stature: float
    lengths: MappingProxyType[str, float]
    segment_offsets: NDArray[np.float64]
    keypoint_segments: NDArray[np.intp]
    joint_centres_local: NDArray[np.float64]
    keypoint_offsets: NDArray[np.float64]
    marker_labels: tuple[str, ...]
    marker_segments: NDArray[np.intp]
    marker_local: NDArray[np.float64]
    soft_tissue_mm: NDArray[np.float64]
    capsules: NDArray[np.float64]
    capsule_radii: NDArray[np.float64]
    contact_local: NDArray[np.float64]
    contact_segments: NDArray[np.intp]
    face_normals_local: NDArray[np.float64]

    @property
    def keypoints_local(self) -> NDArray[np.float64]:
        """COCO keypoints in their segment frames, shape (17, 3)."""
        return self.joint_centres_local + self.keypoint_offsets

    def markers_on(self, segment: str) -> tuple[str, ...]:
        """Labels of the markers riding ``segment`` (a name from SEGMENTS)."""
        s = SEGMENT_INDEX[segment]
        return tuple(lab for lab, seg in zip(self.marker_labels, self.marker_segments) if seg == s)


def _mirror(p: ArrayLike) -> NDArray[np.float64]:
    p = np.array(p, dtype=float)
    p[..., 1] *= -1
    return p


def make_subject(*, seed: int = 0, stature: float | None = None, name: str = "S01", soft_tissue_mm: float = 3.0,
                 markerset: MarkerSet | None = None) -> Subject:
    """A subject with anthropometric segment lengths and the default marker set.

    Parameters
    ----------
    seed : int
        Seeds stature (if not given) and the small individual deviations.
    stature : float, optional
        mm; default drawn around 1750 mm (SD 60 mm).
    soft_tissue_mm : float
        RMS 3D soft-tissue displacement of a typical skin marker, mm; markers
        over muscle (thigh, upper arm) move up to twice as much, hat and shoe
        markers about half.
    markerset : MarkerSet, optional
        Only its labels are used (default: the lab-default set); every label
        must be one this body model places.

    Returns
    -------
    Subject
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B1EC7]))
    H = float(stature) if stature is not None else float(np.clip(rng.normal(1750.0, 60.0), 1550.0, 1950.0))
    r = {k: v * H * (1.0 + rng.normal(0.0, 0.02)) for k, v in _RATIOS.items()}
    thigh = r["hip_height"] - r["knee_height"]
    shank = r["knee_height"] - r["ankle_height"]
    ankle_h = r["ankle_height"]
    pelvis_width = 0.14 * H * (1.0 + rng.normal(0.0, 0.03))       # inter-ASIS distance
    hjc_y = 0.36 * pelvis_width                                     # Bell et al.
    lumbar_z = 0.30 * pelvis_width + 20.0                           # L5/S1 just above the ASIS
    trunk = r["shoulder_height"] - r["hip_height"]                  # hip to shoulder height
    gh_y = 0.5 * r["shoulder_width"] - 35.0                         # glenohumeral centre, medial of acromion
    gh_z = trunk - lumbar_z
    neck_z = gh_z + 45.0
    L = {"stature": H, "thigh": thigh, "shank": shank, "ankle_height": ankle_h,
         "upper_arm": r["upper_arm"], "forearm": r["forearm"], "hand": r["hand"],
         "foot_length": r["foot_length"], "pelvis_width": pelvis_width, "trunk": trunk,
         "shoulder_width": r["shoulder_width"], "hip_width": r["hip_width"]}

    offsets = np.zeros((len(SEGMENTS), 3))
    offsets[SEGMENT_INDEX["thorax"]] = (-15.0, 0.0, lumbar_z)
    offsets[SEGMENT_INDEX["head"]] = (-25.0, 0.0, neck_z)
    offsets[SEGMENT_INDEX["l_upper_arm"]] = (-10.0, gh_y, gh_z)
    offsets[SEGMENT_INDEX["r_upper_arm"]] = _mirror((-10.0, gh_y, gh_z))
    offsets[SEGMENT_INDEX["l_forearm"]] = offsets[SEGMENT_INDEX["r_forearm"]] = (0.0, 0.0, -r["upper_arm"])
    offsets[SEGMENT_INDEX["l_thigh"]] = (0.0, hjc_y, 0.0)
    offsets[SEGMENT_INDEX["r_thigh"]] = (0.0, -hjc_y, 0.0)
    offsets[SEGMENT_INDEX["l_shank"]] = offsets[SEGMENT_INDEX["r_shank"]] = (0.0, 0.0, -thigh)
    offsets[SEGMENT_INDEX["l_foot"]] = offsets[SEGMENT_INDEX["r_foot"]] = (0.0, 0.0, -shank)

    # Head landmarks relative to the neck base (head frame origin).
    eye_z = 0.936 * H - r["shoulder_height"] - 45.0
    S = SEGMENT_INDEX
    centre: dict[str, tuple[str, ArrayLike]] = {}
    offset: dict[str, ArrayLike] = {}
    centre["nose"] = ("head", (108.0, 0.0, eye_z - 35.0))
    centre["left_eye"] = ("head", (88.0, 32.0, eye_z))
    centre["left_ear"] = ("head", (5.0, 72.0, eye_z - 15.0))
    centre["left_shoulder"] = ("thorax", (-10.0, gh_y, gh_z))
    centre["left_elbow"] = ("l_upper_arm", (0.0, 0.0, -r["upper_arm"]))
    centre["left_wrist"] = ("l_forearm", (0.0, 0.0, -r["forearm"]))
    centre["left_hip"] = ("pelvis", (0.0, hjc_y, 0.0))
    centre["left_knee"] = ("l_thigh", (0.0, 0.0, -thigh))
    centre["left_ankle"] = ("l_shank", (0.0, 0.0, -shank))
    # Detector (COCO) minus anatomical centre, left side, segment frame (mm).
    offset["nose"] = (4.0, 0.0, 2.0)
    offset["left_eye"] = (3.0, 2.0, 0.0)
    offset["left_ear"] = (-5.0, 6.0, 4.0)
    offset["left_shoulder"] = (5.0, 18.0, 32.0)
    offset["left_elbow"] = (-8.0, 4.0, 12.0)
    offset["left_wrist"] = (6.0, 3.0, -14.0)
    offset["left_hip"] = (-6.0, 38.0, 30.0)
    offset["left_knee"] = (12.0, 2.0, 10.0)
    offset["left_ankle"] = (-4.0, 4.0, -12.0)
    jitter = rng.normal(0.0, 2.0, (N_JOINTS, 3))
    kp_seg = np.zeros(N_JOINTS, dtype=int)
    jc = np.zeros((N_JOINTS, 3))
    ko = np.zeros((N_JOINTS, 3))
    for j, joint in enumerate(JOINT_NAMES):
        left = joint.replace("right_", "left_")
        seg, pos = centre[left]
        pos, off = np.array(pos, float), np.array(offset[left], float) + jitter[j]
        if joint.startswith("right_"):
            seg = "r_" + seg[2:] if seg.startswith("l_") else seg
            pos, off = _mirror(pos), _mirror(off)
        kp_seg[j] = S[seg]
        jc[j] = pos
        ko[j] = off

    # Markers, left side (mirrored for the right): segment, position in its frame.
    ua, fa = r["upper_arm"], r["forearm"]
    head_top = H - r["shoulder_height"] - 45.0
    mk = {
        "HATF": ("head", (95.0, 0.0, head_top - 35.0)),
        "HATL": ("head", (-5.0, 88.0, head_top - 45.0)),
        "HATR": ("head", (-5.0, -88.0, head_top - 45.0)),
        "C7": ("thorax", (-85.0, 0.0, gh_z + 55.0)),
        "CLAV": ("thorax", (65.0, 0.0, gh_z + 5.0)),
        "STRN": ("thorax", (105.0, 0.0, gh_z - 170.0)),
        "LSHO": ("thorax", (-8.0, gh_y + 22.0, gh_z + 52.0)),
        "LUPA": ("l_upper_arm", (-5.0, 52.0, -0.5 * ua)),
        "LELB": ("l_upper_arm", (-5.0, 40.0, -ua)),
        "LELM": ("l_upper_arm", (-5.0, -38.0, -ua + 5.0)),
        "LFRA": ("l_forearm", (-30.0, 12.0, -0.5 * fa)),
        "LWRA": ("l_forearm", (0.0, 33.0, -fa)),
        "LWRB": ("l_forearm", (-8.0, -27.0, -fa + 4.0)),
        "LASI": ("pelvis", (0.19 * pelvis_width + 22.0, 0.5 * pelvis_width, 0.30 * pelvis_width)),
        "LPSI": ("pelvis", (0.19 * pelvis_width - 0.62 * pelvis_width - 20.0, 0.2 * pelvis_width,
                            0.30 * pelvis_width + 25.0)),
        "LTHI": ("l_thigh", (8.0, 78.0, -0.66 * thigh)),
        "LKNE": ("l_thigh", (0.0, 52.0, -thigh)),
        "LKNM": ("l_thigh", (0.0, -50.0, -thigh + 5.0)),
        "LTIB": ("l_shank", (10.0, 52.0, -0.66 * shank)),
        "LANK": ("l_shank", (-12.0, 40.0, -shank - 8.0)),
        "LMED": ("l_shank", (6.0, -38.0, -shank + 6.0)),
        "LHEE": ("l_foot", (-72.0, 0.0, -ankle_h + 30.0)),
        "LTOE": ("l_foot", (r["foot_length"] - 120.0, 8.0, -ankle_h + 45.0)),
    }
    placed = {}
    for lab, (seg, pos) in mk.items():
        placed[lab] = (seg, np.array(pos, float))
        if lab.startswith("L"):
            placed["R" + lab[1:]] = ("r_" + seg[2:] if seg.startswith("l_") else seg, _mirror(pos))
    labels = (markerset or default_markerset()).markers
    labels = tuple(labels) if labels is not None else tuple(placed)
    unknown = [m for m in labels if m not in placed]
    if unknown:
        raise ValueError(f"the synthetic body places no marker named {', '.join(unknown)}; "
                         f"it knows {', '.join(sorted(placed))}")
    # Small individual placement differences (mm), as between sessions.
    m_local = np.stack([placed[m][1] for m in labels]) + rng.normal(0.0, 3.0, (len(labels), 3))
    m_seg = np.array([S[placed[m][0]] for m in labels])
    sigma = np.array([soft_tissue_mm * _SOFT_TISSUE_SCALE.get(m, 1.0) for m in labels])

    caps = np.zeros((len(SEGMENTS), 2, 3))
    rad = np.zeros(len(SEGMENTS))
    caps[S["pelvis"]] = [(-20.0, 0.5 * r["hip_width"] - 95.0, 30.0), (-20.0, -(0.5 * r["hip_width"] - 95.0), 30.0)]
    rad[S["pelvis"]] = 95.0
    caps[S["thorax"]] = [(-10.0, 0.0, 80.0), (-10.0, 0.0, gh_z - 40.0)]
    rad[S["thorax"]] = 0.068 * H
    caps[S["head"]] = [(15.0, 0.0, 0.05 * H), (15.0, 0.0, 0.11 * H)]
    rad[S["head"]] = 0.05 * H
    for side in "lr":
        caps[S[f"{side}_upper_arm"]] = [(0.0, 0.0, -30.0), (0.0, 0.0, -ua)]
        rad[S[f"{side}_upper_arm"]] = 45.0
        caps[S[f"{side}_forearm"]] = [(0.0, 0.0, -20.0), (0.0, 0.0, -fa - 0.6 * r["hand"])]
        rad[S[f"{side}_forearm"]] = 36.0
        caps[S[f"{side}_thigh"]] = [(0.0, 0.0, -40.0), (0.0, 0.0, -thigh + 30.0)]
        rad[S[f"{side}_thigh"]] = 68.0
        caps[S[f"{side}_shank"]] = [(-10.0, 0.0, -30.0), (0.0, 0.0, -shank + 20.0)]
        rad[S[f"{side}_shank"]] = 50.0
        caps[S[f"{side}_foot"]] = [(-40.0, 0.0, -ankle_h + 35.0), (r["foot_length"] - 110.0, 0.0, -ankle_h + 30.0)]
        rad[S[f"{side}_foot"]] = 35.0

    heel = (-70.0, 0.0, -ankle_h)
    toe = (r["foot_length"] - 75.0, 0.0, -ankle_h)
    contact = np.array([heel, toe, heel, toe], float)
    contact_seg = np.array([S["l_foot"], S["l_foot"], S["r_foot"], S["r_foot"]])

    normals = np.zeros((N_JOINTS, 3))
    normals[JOINT_NAMES.index("nose")] = (1.0, 0.0, 0.0)
    normals[JOINT_NAMES.index("left_eye")] = (0.95, 0.3, 0.0)
    normals[JOINT_NAMES.index("right_eye")] = (0.95, -0.3, 0.0)
    normals[JOINT_NAMES.index("left_ear")] = (-0.1, 1.0, 0.0)
    normals[JOINT_NAMES.index("right_ear")] = (-0.1, -1.0, 0.0)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)

    arrays = dict(segment_offsets=offsets, keypoint_segments=kp_seg, joint_centres_local=jc,
                  keypoint_offsets=ko, marker_segments=m_seg, marker_local=m_local, soft_tissue_mm=sigma,
                  capsules=caps, capsule_radii=rad, contact_local=contact, contact_segments=contact_seg,
                  face_normals_local=normals)
    for a in arrays.values():
        a.setflags(write=False)
    return Subject(name=str(name), stature=H, lengths=MappingProxyType(L), marker_labels=labels, **arrays)
