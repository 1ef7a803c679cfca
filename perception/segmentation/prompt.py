"""Prompts by measurable attributes, shared by every segmentation backend.

A backend finds objects; this module measures what a prompt can ask about (colour, size,
position) and picks the detections a prompt names.

Prompt grammar (case-insensitive; words split on anything but letters)
----------------------------------------------------------------------
- ``""``, ``"object"``, ``"objects"``, ``"all"``, ``"everything"``: every detection.
- Colour words filter (several colours: any of them): red, orange, yellow, green, cyan (teal),
  blue, purple (violet), pink (magenta), brown, white, grey (gray), black. A detection matches a
  colour when it is its majority colour or covers at least :data:`COLOUR_MIN_FRACTION` of its
  pixels.
- Picker words keep one detection: size — "small"/"smallest", "large"/"largest"/"big"/"biggest"
  (by the volume estimate), "tall"/"tallest", "short"/"shortest" (by height above the table);
  position — "left"/"leftmost", "right"/"rightmost", "nearest"/"closest"/"near"/"close",
  "farthest"/"furthest"/"far". **Left and right are in the image as the camera sees it**:
  "left" is the smallest image column ``u`` of the mask's centroid (the left of the picture, which
  is the camera's left). Near / far is the distance from the camera to the centroid of the
  visible points.
- Colours filter first, then pickers pick. Several pickers ("the large one on the left") pick the
  detection with the smallest sum of ranks over the pickers (ties: the first picker decides).
- Filler words ("the", "one", "on", ...) are skipped silently; any other word is ignored with a
  note in the message, and when nothing measurable remains the prompt means "all" (also noted).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np

COLOUR_MIN_FRACTION = 0.35  # a colour covering this share of an object's pixels names it too

COLOUR_WORDS = {
    "red": "red", "orange": "orange", "yellow": "yellow", "green": "green", "cyan": "cyan",
    "teal": "cyan", "turquoise": "cyan", "blue": "blue", "purple": "purple", "violet": "purple",
    "pink": "pink", "magenta": "pink", "brown": "brown", "white": "white", "grey": "grey",
    "gray": "grey", "silver": "grey", "black": "black",
}
COLOUR_NAMES = ("red", "orange", "yellow", "green", "cyan", "blue", "purple", "pink", "brown",
                "white", "grey", "black")

# picker word -> (attribute, True when the largest value wins)
PICKER_WORDS = {
    "small": ("volume_m3", False), "smallest": ("volume_m3", False), "smaller": ("volume_m3", False),
    "tiny": ("volume_m3", False), "little": ("volume_m3", False),
    "large": ("volume_m3", True), "largest": ("volume_m3", True), "larger": ("volume_m3", True),
    "big": ("volume_m3", True), "biggest": ("volume_m3", True), "bigger": ("volume_m3", True),
    "tall": ("height_m", True), "tallest": ("height_m", True), "taller": ("height_m", True),
    "highest": ("height_m", True),
    "short": ("height_m", False), "shortest": ("height_m", False), "shorter": ("height_m", False),
    "flat": ("height_m", False), "flattest": ("height_m", False), "lowest": ("height_m", False),
    "left": ("u_px", False), "leftmost": ("u_px", False),
    "right": ("u_px", True), "rightmost": ("u_px", True),
    "nearest": ("distance_m", False), "closest": ("distance_m", False), "near": ("distance_m", False),
    "close": ("distance_m", False), "closer": ("distance_m", False), "nearer": ("distance_m", False),
    "farthest": ("distance_m", True), "furthest": ("distance_m", True), "far": ("distance_m", True),
    "farther": ("distance_m", True), "further": ("distance_m", True),
}
ALL_WORDS = {"object", "objects", "all", "everything", "every", "each", "any", "thing", "things",
             "item", "items"}
FILLER_WORDS = {"the", "a", "an", "one", "ones", "on", "in", "at", "of", "to", "from", "and", "or",
                "with", "is", "that", "which", "side", "most", "please", "pick", "up", "grab",
                "get", "me", "it", "this", "those", "these", "coloured", "colored", "color",
                "colour", "part", "hand", "edge"}


# --------------------------------------------------------------------------- colour
def colour_names(rgb: np.ndarray) -> np.ndarray:
    """Name the colour of each pixel.

    Parameters
    ----------
    rgb : (N, 3) uint8, RGB

    Returns
    -------
    (N,) int, indices into :data:`COLOUR_NAMES`

    Thresholds (HSV, hue in degrees, S and V in [0, 1]): V < 0.18 is black; S < 0.2 is white
    (V > 0.7), grey or black (V < 0.3); otherwise by hue: red < 12 or >= 340, orange < 40,
    yellow < 72, green < 165, cyan < 200, blue < 255, purple < 290, pink < 340; a dim orange or
    yellow (V < 0.65 and < 0.5) is brown and a pale red (S < 0.45, V > 0.7) is pink. Shading by
    the light changes V much more than H and S, so these survive a shaded side.
    """
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 1, 3)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(float)
    h, s, v = hsv[:, 0] * 360.0 / 256.0, hsv[:, 1] / 255.0, hsv[:, 2] / 255.0
    idx = {n: i for i, n in enumerate(COLOUR_NAMES)}
    out = np.full(len(h), idx["pink"])
    bounds = [(12, "red"), (40, "orange"), (72, "yellow"), (165, "green"), (200, "cyan"),
              (255, "blue"), (290, "purple"), (340, "pink")]
    for hi, name in reversed(bounds):
        out[h < hi] = idx[name]
    out[h >= 340] = idx["red"]
    out[(out == idx["orange"]) & (v < 0.65)] = idx["brown"]
    out[(out == idx["yellow"]) & (v < 0.5)] = idx["brown"]
    out[(out == idx["red"]) & (s < 0.45) & (v > 0.7)] = idx["pink"]
    grey = s < 0.2
    out[grey] = idx["grey"]
    out[grey & (v > 0.7)] = idx["white"]
    out[grey & (v < 0.3)] = idx["black"]
    out[v < 0.18] = idx["black"]
    return out


def colour_summary(rgb: np.ndarray) -> tuple[str, dict[str, float], list[int]]:
    """Majority colour name, the share of each name covering >= 5 % of the pixels, mean RGB.

    rgb : (N, 3) uint8 pixels of one object (N >= 1)
    """
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    if len(rgb) == 0:
        raise ValueError("colour_summary: no pixels")
    counts = np.bincount(colour_names(rgb), minlength=len(COLOUR_NAMES)) / len(rgb)
    fractions = {COLOUR_NAMES[i]: round(float(f), 3) for i, f in enumerate(counts) if f >= 0.05}
    return COLOUR_NAMES[int(np.argmax(counts))], fractions, [int(round(c)) for c in rgb.mean(0)]


# --------------------------------------------------------------------------- attributes
def measure(rgb: np.ndarray, mask: np.ndarray, points_world: np.ndarray, plane: np.ndarray,
            camera_position: np.ndarray, grid: float = 0.003) -> dict:
    """Attributes of one object that prompts can ask about (plain JSON-ready values).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 image
    mask : (H, W) bool, the object's pixels
    points_world : (N, 3) float, world frame (m), the object's back-projected points with depth
    plane : (4,) float, table plane ``a x + b y + c z + d = 0`` with unit normal pointing up
    camera_position : (3,) float, world (m)
    grid : float, m, cell size of the top-down grid for the footprint and volume estimates

    Returns
    -------
    dict with ``colour`` (name), ``colour_fractions``, ``rgb`` (mean, 0-255), ``pixels``,
    ``box_px``, ``u_px`` / ``v_px`` (mask centroid, image columns / rows), ``height_m`` (98th
    percentile of the height above the plane), ``footprint_m2`` (the top-down grid cells, of
    ``grid`` metres, that visible points fall in), ``volume_m3`` (over a top-down grid, the sum of each cell's
    highest point times its area: what is hidden under an overhang counts as full, the cells on
    the outline make small objects up to ~1.5 times too large; good for ranking sizes),
    ``centroid_world`` (mean visible point), ``distance_m`` (camera to that centroid).
    """
    mask = np.asarray(mask, bool)
    v, u = np.nonzero(mask)
    if len(v) == 0:
        raise ValueError("measure: empty mask")
    # colour from the interior (edges blend with the background), all pixels if it is too thin;
    # at most ~4000 pixels (a regular subsample)
    box = np.s_[max(v.min() - 1, 0):v.max() + 2, max(u.min() - 1, 0):u.max() + 2]
    crop = mask[box]
    inner = cv2.erode(crop.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    pix = rgb[box][inner] if inner.sum() >= 20 else rgb[box][crop]
    colour, fractions, mean_rgb = colour_summary(pix[:: max(1, len(pix) // 4000)])
    attrs = {"colour": colour, "colour_fractions": fractions, "rgb": mean_rgb, "pixels": int(len(v)),
             "box_px": [int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1],
             "u_px": round(float(u.mean()), 2), "v_px": round(float(v.mean()), 2)}
    pts = np.asarray(points_world, float).reshape(-1, 3)
    if len(pts) == 0:
        attrs.update(height_m=0.0, footprint_m2=0.0, volume_m3=0.0, centroid_world=None, distance_m=None)
        return attrs
    n, d = np.asarray(plane[:3], float), float(plane[3])
    h = np.clip(pts @ n + d, 0.0, None)
    # top-down grid in the plane's frame
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    flat = np.stack([pts @ e1, pts @ e2], 1)
    cells = np.floor(flat / grid).astype(np.int64)
    cells -= cells.min(0)
    key = cells[:, 0] * (cells[:, 1].max() + 1) + cells[:, 1]
    order = np.argsort(key)
    starts = np.r_[0, np.nonzero(np.diff(key[order]))[0] + 1]
    top = np.maximum.reduceat(h[order], starts)
    footprint = len(starts) * grid ** 2
    centroid = pts.mean(0)
    attrs.update(height_m=round(float(np.percentile(h, 98)), 4),
                 footprint_m2=round(footprint, 6),
                 volume_m3=round(float(top.sum() * grid ** 2), 7),
                 centroid_world=[round(float(c), 4) for c in centroid],
                 distance_m=round(float(np.linalg.norm(centroid - np.asarray(camera_position, float))), 4))
    return attrs


# --------------------------------------------------------------------------- prompts
@dataclass
class Query:
    """A parsed prompt: colour filters, pickers in order, ignored words, and notes."""

    text: str
    colours: list[str] = field(default_factory=list)
    pickers: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    @property
    def selects_all(self) -> bool:
        return not self.colours and not self.pickers


def parse(prompt: str) -> Query:
    """Split a prompt into colour words, picker words and ignored (unknown) words."""
    if prompt is None:
        prompt = ""
    if not isinstance(prompt, str):
        raise TypeError(f"prompt must be a string, got {type(prompt).__name__} {prompt!r}")
    q = Query(prompt)
    for word in re.findall(r"[a-z]+", prompt.lower()):
        if word in COLOUR_WORDS:
            if COLOUR_WORDS[word] not in q.colours:
                q.colours.append(COLOUR_WORDS[word])
        elif word in PICKER_WORDS:
            q.pickers.append(word)
        elif word in ALL_WORDS or word in FILLER_WORDS:
            continue
        elif word.endswith("s") and word[:-1] in COLOUR_WORDS:  # "reds"
            q.colours.append(COLOUR_WORDS[word[:-1]])
        else:
            q.ignored.append(word)
    return q


def _has_colour(det, colour: str) -> bool:
    a = det.attributes
    return a.get("colour") == colour or a.get("colour_fractions", {}).get(colour, 0.0) >= COLOUR_MIN_FRACTION


def select(detections: list, prompt: str) -> tuple[list, str]:
    """The detections ``prompt`` names, and a message saying what it did.

    Parameters
    ----------
    detections : list of perception.types.Detection whose ``attributes`` come from :func:`measure`
    prompt : str, see the module docstring

    Returns
    -------
    selected : list of Detection (possibly empty), in the input order for filters, the picked one
        for pickers
    message : str, e.g. ``'prompt "purple" matched none of 3 objects (colours: red, blue, yellow)'``
    """
    q = parse(prompt)
    n = len(detections)
    notes = []
    if q.ignored:
        notes.append(f"ignored {', '.join(repr(w) for w in q.ignored)}")
    if q.selects_all:
        if q.ignored:
            notes.append("nothing measurable left, selecting all")
        msg = f'prompt "{q.text}" selects all {n} object{"s" * (n != 1)}'
        return list(detections), msg + (f" ({'; '.join(notes)})" if notes else "")

    chosen = list(detections)
    if q.colours:
        chosen = [d for d in chosen if any(_has_colour(d, c) for c in q.colours)]
    if chosen and q.pickers:
        ranks = np.zeros(len(chosen))
        first = None
        for word in q.pickers:
            key, largest = PICKER_WORDS[word]
            values = np.array([float(d.attributes.get(key) if d.attributes.get(key) is not None else np.nan)
                               for d in chosen])
            values = np.where(np.isnan(values), -np.inf if largest else np.inf, values)
            r = np.argsort(np.argsort(-values if largest else values, kind="stable"), kind="stable")
            ranks += r
            first = r if first is None else first
        best = np.lexsort((first, ranks))[0]
        chosen = [chosen[best]]
    if chosen:
        what = ", ".join(d.label for d in chosen)
        msg = f'prompt "{q.text}" selected {len(chosen)} of {n}: {what}'
    else:
        present = list(dict.fromkeys(d.attributes.get("colour", "?") for d in detections))
        msg = (f'prompt "{q.text}" matched none of {n} object{"s" * (n != 1)}'
               + (f" (colours: {', '.join(present)})" if n else ""))
    return chosen, msg + (f" ({'; '.join(notes)})" if notes else "")
