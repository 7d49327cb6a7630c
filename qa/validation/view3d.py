"""The 3D view of the QA report: markerless and marker-derived skeletons over time, in the page itself.

A ``<canvas>`` and a small script of its own (no library, no CDN, no network):
the trials' joints travel as JSON in the page (whole millimetres, ``null``
where missing), and the script draws both skeletons overlaid in an
orthographic view of the world (Z up) that a drag of the mouse turns, with
play/pause, a frame slider and a choice of trial. Long trials are thinned to
every k-th frame so that the page stays under :data:`MAX_FRAMES` frames of
joints in all (about 0.5 kB a frame); the slider then steps k frames and says
so.
"""
import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from sportspose.protocols.skeleton import BONES
from sportspose.qa.validation.report_html import Html

if TYPE_CHECKING:
    from sportspose.qa.validation.workbench import QAScores

ViewTrial = tuple[str, ArrayLike, "ArrayLike | None"]

MAX_FRAMES = 4000           # frames of joints in one report, over all trials (about 2 MB of JSON)
PRED_COLOUR = "#1f77b4"
REF_COLOUR = "#d62dd6"


def _joints_json(joints: ArrayLike) -> list[Any]:
    """(n_frames, 17, 3) mm -> nested lists of whole mm, ``[None, None, None]`` where a joint is missing."""
    arr = np.asarray(joints, dtype=float)
    ok = np.isfinite(arr).all(axis=-1, keepdims=True)
    whole = np.round(np.where(ok, arr, 0.0)).astype(np.int64).astype(object)
    whole[~np.broadcast_to(ok, whole.shape)] = None
    return list(whole.tolist())                        # one conversion, no loop over frames or joints


def view_data(trials: Sequence[ViewTrial], *, fps: float, max_frames: int = MAX_FRAMES) -> dict[str, Any]:
    """The view's data: per trial its name, frame step and joints.

    Parameters
    ----------
    trials : sequence of (str, ndarray, ndarray or None)
        Name, markerless joints (n_frames, 17, 3) mm and marker-derived joints
        (same shape) or None.
    fps : float
    max_frames : int
        Frames kept over all trials; each trial keeps every k-th frame, the same k for all.

    Returns
    -------
    dict
        ``fps``, ``bones`` and ``trials`` (``name``, ``step``, ``n_frames``,
        ``pred``, ``ref`` as nested lists of whole mm, None where missing).
    """
    lengths = [len(np.asarray(p)) for _, p, _ in trials]
    step = max(1, int(np.ceil(sum(lengths) / max_frames)))
    while sum(-(-n // step) for n in lengths) > max_frames:     # each trial keeps ceil(n / step) frames
        step += 1
    out = []
    for name, pred, ref in trials:
        out.append({"name": str(name), "step": step, "n_frames": int(len(np.asarray(pred))),
                    "pred": _joints_json(np.asarray(pred)[::step]),
                    "ref": None if ref is None else _joints_json(np.asarray(ref)[::step])})
    return {"fps": float(fps), "bones": [list(b) for b in BONES], "trials": out}


_SCRIPT = r"""
(function () {
  var data = JSON.parse(document.getElementById("view3d-data").textContent);
  var canvas = document.getElementById("view3d-canvas"), ctx = canvas.getContext("2d");
  var slider = document.getElementById("view3d-frame"), choice = document.getElementById("view3d-trial");
  var button = document.getElementById("view3d-play"), label = document.getElementById("view3d-label");
  var state = {trial: 0, index: 0, azimuth: -0.6, elevation: 0.35, timer: null, box: null};
  function bounds(t) {
    var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    [t.pred, t.ref].forEach(function (frames) {
      if (!frames) return;
      frames.forEach(function (f) { f.forEach(function (p) {
        if (!p || p[0] === null) return;
        for (var k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); }
      }); });
    });
    if (!isFinite(lo[0])) { lo = [-1000, -1000, 0]; hi = [1000, 1000, 2000]; }
    return {lo: lo, hi: hi};
  }
  function project(p, box) {
    var cx = (box.lo[0] + box.hi[0]) / 2, cy = (box.lo[1] + box.hi[1]) / 2, cz = (box.lo[2] + box.hi[2]) / 2;
    var x = p[0] - cx, y = p[1] - cy, z = p[2] - cz;
    var ca = Math.cos(state.azimuth), sa = Math.sin(state.azimuth);
    var ce = Math.cos(state.elevation), se = Math.sin(state.elevation);
    var u = -sa * x + ca * y, depth = ca * x + sa * y;
    var v = z * ce - depth * se;
    var span = Math.max(box.hi[0] - box.lo[0], box.hi[1] - box.lo[1], box.hi[2] - box.lo[2], 500) * 1.15;
    var s = Math.min(canvas.width, canvas.height) / span;
    return [canvas.width / 2 + s * u, canvas.height / 2 - s * v];
  }
  function skeleton(frame, colour, box, width) {
    if (!frame) return;
    ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = width;
    data.bones.forEach(function (b) {
      var p = frame[b[0]], q = frame[b[1]];
      if (!p || !q || p[0] === null || q[0] === null) return;
      var a = project(p, box), c = project(q, box);
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(c[0], c[1]); ctx.stroke();
    });
    frame.forEach(function (p) {
      if (!p || p[0] === null) return;
      var a = project(p, box);
      ctx.beginPath(); ctx.arc(a[0], a[1], width + 1.5, 0, 2 * Math.PI); ctx.fill();
    });
  }
  function floor(box) {
    ctx.strokeStyle = "#dddddd"; ctx.lineWidth = 1;
    var step = 500, z = box.lo[2];
    var x0 = Math.floor(box.lo[0] / step) * step - step, x1 = Math.ceil(box.hi[0] / step) * step + step;
    var y0 = Math.floor(box.lo[1] / step) * step - step, y1 = Math.ceil(box.hi[1] / step) * step + step;
    for (var x = x0; x <= x1; x += step) { line([x, y0, z], [x, y1, z], box); }
    for (var y = y0; y <= y1; y += step) { line([x0, y, z], [x1, y, z], box); }
    var o = [x0, y0, z];
    [["#d62728", [x0 + step, y0, z], "X"], ["#2ca02c", [x0, y0 + step, z], "Y"],
     ["#1f1f1f", [x0, y0, z + step], "Z"]].forEach(function (axis) {
      ctx.strokeStyle = axis[0]; ctx.lineWidth = 2; line(o, axis[1], box);
      var e = project(axis[1], box); ctx.fillStyle = axis[0]; ctx.fillText(axis[2], e[0] + 3, e[1] - 3);
    });
  }
  function line(p, q, box) {
    var a = project(p, box), c = project(q, box);
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(c[0], c[1]); ctx.stroke();
  }
  function draw() {
    var t = data.trials[state.trial];
    ctx.fillStyle = "#ffffff"; ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.font = "13px sans-serif";
    floor(state.box);
    if (t.ref) skeleton(t.ref[state.index], "__REF__", state.box, 2);
    skeleton(t.pred[state.index], "__PRED__", state.box, 3);
    var frame = state.index * t.step;
    label.textContent = "frame " + frame + " / " + t.n_frames + ", t " + (frame / data.fps).toFixed(3) + " s" +
      (t.step > 1 ? " (every " + t.step + "th frame)" : "");
    ctx.fillStyle = "__PRED__"; ctx.fillText("markerless", 10, 18);
    if (t.ref) { ctx.fillStyle = "__REF__"; ctx.fillText("marker-derived", 10, 36); }
    canvas.dataset.frame = String(frame); canvas.dataset.trial = t.name;
  }
  function setTrial(i) {
    state.trial = i; state.index = 0; state.box = bounds(data.trials[i]);
    slider.max = String(data.trials[i].pred.length - 1); slider.value = "0"; draw();
  }
  function setFrame(i) { state.index = Math.max(0, Math.min(i, data.trials[state.trial].pred.length - 1));
    slider.value = String(state.index); draw(); }
  data.trials.forEach(function (t, i) {
    var o = document.createElement("option"); o.value = String(i); o.textContent = t.name; choice.appendChild(o);
  });
  choice.addEventListener("change", function () { setTrial(Number(choice.value)); });
  slider.addEventListener("input", function () { setFrame(Number(slider.value)); });
  button.addEventListener("click", function () {
    if (state.timer) { clearInterval(state.timer); state.timer = null; button.textContent = "play"; return; }
    button.textContent = "pause";
    var t = data.trials[state.trial];
    state.timer = setInterval(function () {
      setFrame((state.index + 1) % data.trials[state.trial].pred.length);
    }, Math.max(10, 1000 * t.step / data.fps));
  });
  var drag = null;
  canvas.addEventListener("mousedown", function (e) { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", function () { drag = null; });
  canvas.addEventListener("mousemove", function (e) {
    if (!drag) return;
    state.azimuth += (e.clientX - drag[0]) * 0.01;
    state.elevation = Math.max(-1.5, Math.min(1.5, state.elevation + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY]; draw();
  });
  window.sportsposeView3d = {setTrial: setTrial, setFrame: setFrame, draw: draw};
  setTrial(0);
})();
"""


def section_html(trials: Sequence[ViewTrial], *, fps: float) -> Html:
    """The report section: controls, the canvas, the data and the script.

    Parameters
    ----------
    trials : sequence of (str, ndarray, ndarray or None)
        As :func:`view_data`.
    fps : float
    """
    if not trials:
        return Html('<section id="view3d"><h2>3D view</h2><p class="note">No trial to show.</p></section>')
    data = json.dumps(view_data(trials, fps=fps), separators=(",", ":"))
    data = data.replace("</", "<\\/")            # the JSON cannot close its script element
    script = _SCRIPT.replace("__PRED__", PRED_COLOUR).replace("__REF__", REF_COLOUR)
    return Html(
        '<section id="view3d"><h2>3D view</h2>'
        '<p class="note">The markerless joints (blue) and the marker-derived joints (magenta) of each evaluation '
        "trial over time, world frame (Z up, 0.5 m floor grid at the lowest joint). Drag the view to turn it.</p>"
        '<div class="view3d-controls"><label>trial <select id="view3d-trial"></select></label> '
        '<button id="view3d-play" type="button">play</button> '
        '<input id="view3d-frame" type="range" min="0" max="0" value="0" step="1" style="width:520px"> '
        '<span id="view3d-label"></span></div>'
        '<canvas id="view3d-canvas" width="900" height="520" style="border:1px solid #ccc;cursor:grab"></canvas>'
        f'<script type="application/json" id="view3d-data">{data}</script>'
        f"<script>{script}</script></section>")


def qa_section(result: "QAScores") -> Html:
    """The 3D view of a QA result's evaluation trials (markerless and marker-derived joints)."""
    trials: list[ViewTrial] = [(t.name, t.prediction, t.reference) for t in result.evaluation]
    return section_html(trials, fps=result.session.fps)
