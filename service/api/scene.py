"""Plotly figures (plain JSON dicts) of a stored object and of a transfer, for the viewer pages.

A stored object keeps no mesh: each part is drawn as its fitted superquadric surface (a closed mesh from
gtp.superquadric) with the part's stored surface sample as dots. A transfer has the query mesh itself,
drawn with its faces coloured by part. Grasps are jaw segments between the two contacts coloured by
quality; a grasp that carries a 4x4 `pose` also gets a simple gripper outline at that pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.store import repositories
from service.store.models import ObjectRow, PartRow

PART_COLOURS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f",
)  # fmt: skip
PLANNED_COLOUR = "#ff7f0e"
ADAPTED_COLOUR = "#9467bd"
QUALITY_SCALE = "Viridis"
SURFACE_RESOLUTION = 24
MAX_DOTS_PER_PART = 400
# Gripper outline (metres, gripper frame: z approach, x closing): finger length, stem length and the
# grasp-centre depth used when a pose comes without contacts (the Franka hand's, docs/api.md).
FINGER_LENGTH = 0.045
STEM_LENGTH = 0.04
DEFAULT_CENTRE_DEPTH = 0.1034


def part_colour(index: int) -> str:
    return PART_COLOURS[index % len(PART_COLOURS)]


# ---- traces -------------------------------------------------------------------------------------
def surface_trace(vertices: np.ndarray, faces: np.ndarray, **style: Any) -> dict[str, Any]:
    """A Mesh3d trace of (v, 3) float vertices and (f, 3) int faces."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    return {
        "type": "mesh3d",
        "x": _rounded(v[:, 0]),
        "y": _rounded(v[:, 1]),
        "z": _rounded(v[:, 2]),
        "i": f[:, 0].tolist(),
        "j": f[:, 1].tolist(),
        "k": f[:, 2].tolist(),
        "flatshading": False,
        "hoverinfo": "name",
        **style,
    }


def dots_trace(points: np.ndarray, colour: str, **style: Any) -> dict[str, Any]:
    """A Scatter3d trace of (n, 3) float points as small dots, at most MAX_DOTS_PER_PART of them."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) > MAX_DOTS_PER_PART:
        p = p[np.linspace(0, len(p) - 1, MAX_DOTS_PER_PART).astype(np.int64)]
    return {
        "type": "scatter3d",
        "mode": "markers",
        "x": _rounded(p[:, 0]),
        "y": _rounded(p[:, 1]),
        "z": _rounded(p[:, 2]),
        "marker": {"size": 2, "color": colour},
        "hoverinfo": "skip",
        **style,
    }


def polyline_trace(
    strokes: np.ndarray, values: np.ndarray | None, text: Sequence[str], name: str, **style: Any
) -> dict[str, Any]:
    """One Scatter3d lines trace of (k, s, 3) strokes (NaN rows break a stroke), coloured by (k,) values.

    values None: the colour in style["line"]; else quality in [0, 1] on QUALITY_SCALE.
    """
    strokes = np.asarray(strokes, dtype=np.float64)
    k, s = strokes.shape[:2]
    # (k, s + 1, 3): a NaN row after every stroke so plotly does not join consecutive strokes
    padded = np.concatenate([strokes, np.full((k, 1, 3), np.nan)], axis=1).reshape(-1, 3)
    line: dict[str, Any] = {"width": 5, **style.pop("line", {})}
    if values is not None:
        colours = np.repeat(np.asarray(values, dtype=np.float64), s + 1)
        line.update(color=_rounded(colours), colorscale=QUALITY_SCALE, cmin=0.0, cmax=1.0)
    return {
        "type": "scatter3d",
        "mode": "lines",
        "name": name,
        "x": _rounded(padded[:, 0]),
        "y": _rounded(padded[:, 1]),
        "z": _rounded(padded[:, 2]),
        "line": line,
        "text": [t for t in text for _ in range(s + 1)],
        "hoverinfo": "text",
        "connectgaps": False,
        **style,
    }


def jaw_strokes(contacts: np.ndarray) -> np.ndarray:
    """(k, 2, 3) strokes: each grasp's segment between its two contacts."""
    return np.asarray(contacts, dtype=np.float64).reshape(-1, 2, 3)


def gripper_strokes(poses: np.ndarray, contacts: np.ndarray | None, widths: np.ndarray) -> np.ndarray:
    """(k, 7, 3) strokes of a gripper outline at each (k, 4, 4) pose: two fingers, palm and stem.

    The fingers sit about the grasp centre (the contacts' midpoint, else DEFAULT_CENTRE_DEPTH along z),
    opened to each (k,) width.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    k = len(poses)
    rotation, translation = poses[:, :3, :3], poses[:, :3, 3]  # (k, 3, 3), (k, 3): world_from_gripper
    if contacts is not None:
        centre_world = np.asarray(contacts, dtype=np.float64).reshape(-1, 2, 3).mean(axis=1)  # (k, 3)
        depth = np.einsum("kji,kj->ki", rotation, centre_world - translation)[:, 2]  # (k,) centre z
    else:
        depth = np.full(k, DEFAULT_CENTRE_DEPTH)
    half = np.maximum(np.asarray(widths, dtype=np.float64).reshape(k) / 2, 0.005)
    base = depth - FINGER_LENGTH * 0.8
    tip = depth + FINGER_LENGTH * 0.2
    zeros = np.zeros(k)
    local = np.stack(
        [
            np.stack([-half, zeros, tip], axis=1),
            np.stack([-half, zeros, base], axis=1),
            np.stack([half, zeros, base], axis=1),
            np.stack([half, zeros, tip], axis=1),
            np.full((k, 3), np.nan),
            np.stack([zeros, zeros, base], axis=1),
            np.stack([zeros, zeros, base - STEM_LENGTH], axis=1),
        ],
        axis=1,
    )  # (k, 7, 3) in the gripper frame
    return np.einsum("kij,ksj->ksi", rotation, local) + translation[:, None, :]


def grasp_traces(
    grasps: Sequence[dict[str, Any]], name: str, labels: Sequence[str], colour: str | None = None
) -> list[dict[str, Any]]:
    """Jaw segments of JSON grasps (coloured by quality, or all in one colour), plus gripper outlines
    for the grasps that carry a pose."""
    if not grasps:
        return []
    contacts = np.array([g["contacts"] for g in grasps], dtype=np.float64)  # (k, 2, 3)
    quality = np.array([g["quality"] for g in grasps], dtype=np.float64)
    values = None if colour else quality
    style: dict[str, Any] = {"line": {"color": colour}} if colour else {}
    if colour is None:
        style["line"] = {"colorbar": {"title": {"text": "quality"}, "len": 0.5, "x": 0.0}}
    traces = [polyline_trace(jaw_strokes(contacts), values, labels, name, legendgroup=name, **style)]
    posed = [i for i, g in enumerate(grasps) if g.get("pose") is not None]
    if posed:
        poses = np.array([grasps[i]["pose"] for i in posed], dtype=np.float64)
        widths = np.array([grasps[i].get("width", 0.0) for i in posed], dtype=np.float64)
        strokes = gripper_strokes(poses, contacts[posed], widths)
        line = {"width": 3, "color": colour or "#444444"}
        traces.append(
            polyline_trace(
                strokes,
                None,
                [labels[i] for i in posed],
                f"{name}: gripper at pose",
                legendgroup=name,
                line=line,
            )
        )
    return traces


# ---- figures ------------------------------------------------------------------------------------
def stored_grasp_views(row: PartRow) -> list[dict[str, Any]]:
    """The part's stored grasps as JSON grasps (with `pose` when the store has one)."""
    views = []
    for g in row.grasps:
        pose = getattr(g, "pose", None)
        views.append(
            {
                "id": g.id,
                "contacts": np.reshape(g.contacts, (2, 3)).tolist(),
                "width": g.width,
                "quality": g.quality,
                "pose": None if pose is None else np.reshape(pose, (4, 4)).tolist(),
            }
        )
    return views


def part_traces(row: PartRow, colour: str, name: str, offset: np.ndarray | None = None) -> list[dict]:
    """A stored part: its superquadric surface and its stored surface sample, moved by offset."""
    shift = np.zeros(3) if offset is None else offset
    mesh = repositories.superquadric_of(row).to_mesh(SURFACE_RESOLUTION)
    group = {"legendgroup": name, "name": name}
    surface = surface_trace(mesh.vertices + shift, mesh.faces, color=colour, opacity=0.35, **group)
    dots = dots_trace(repositories.points_of(row) + shift, colour, showlegend=False, **group)
    return [surface, dots]


def object_figure(row: ObjectRow, parts: dict[int, PartRow]) -> dict[str, Any]:
    """The figure of a stored object: every part coloured, every stored grasp by quality."""
    data: list[dict[str, Any]] = []
    grasps: list[dict[str, Any]] = []
    labels: list[str] = []
    for part in row.parts:
        full = parts.get(part.id, part)
        name = f"part {part.index} (id {part.id}, {part.n_faces} faces)"
        data += part_traces(full, part_colour(part.index), name)
        for g in stored_grasp_views(full):
            grasps.append(g)
            labels.append(
                f"grasp {g['id']} of part {part.id}: quality {g['quality']:.2f}, width {g['width']:.3f} m"
            )
    data += grasp_traces(grasps, f"{len(grasps)} stored grasps", labels)
    title = f"object {row.id}: {row.name}" + (f" ({row.category})" if row.category else "")
    return {"data": data, "layout": _layout(title, {"scene": _scene((0.0, 1.0))})}


def transfer_figure(
    mesh_vertices: np.ndarray,
    mesh_faces: np.ndarray,
    face_labels: np.ndarray,
    result: dict[str, Any],
    stored: dict[int, PartRow],
) -> dict[str, Any]:
    """The figure of a transfer: left, the query mesh by part with its grasps (transferred by quality,
    adapted and planned each in one colour); right, each query part's best stored match with the grasps
    used as sources."""
    labels = np.asarray(face_labels, dtype=np.int64)
    data: list[dict[str, Any]] = []
    for part in result["parts"]:
        index = int(part["index"])
        faces = np.asarray(mesh_faces)[labels == index]
        data.append(
            surface_trace(
                mesh_vertices,
                faces,
                color=part_colour(index),
                opacity=0.3,
                name=f"query part {index} ({part['n_faces']} faces)",
                scene="scene",
            )
        )
    transferred = [g for g in result["grasps"] if g["origin"] == "transferred"]
    adapted = [g for g in result["grasps"] if g["origin"] == "adapted"]
    planned = [g for g in result["grasps"] if g["origin"] == "planned"]
    data += _scene_of(
        grasp_traces(transferred, f"{len(transferred)} transferred", _sources(transferred)), "scene"
    )
    data += _scene_of(
        grasp_traces(
            adapted, f"{len(adapted)} adapted from stored grasps", _sources(adapted), ADAPTED_COLOUR
        ),
        "scene",
    )
    data += _scene_of(
        grasp_traces(planned, f"{len(planned)} planned on the query", _sources(planned), PLANNED_COLOUR),
        "scene",
    )
    data += _matched_traces(result, stored)
    layout = _layout(
        "transfer: query parts and grasps (left), best stored match per part (right)",
        {"scene": _scene((0.0, 0.6)), "scene2": _scene((0.6, 1.0))},
    )
    return {"data": data, "layout": layout}


def _matched_traces(result: dict[str, Any], stored: dict[int, PartRow]) -> list[dict[str, Any]]:
    """Each query part's best match, laid side by side along x, with the source grasps drawn on it."""
    used = {int(g["source_grasp_id"]) for g in result["grasps"] if g.get("source_grasp_id") is not None}
    data: list[dict[str, Any]] = []
    cursor = 0.0
    for part in result["parts"]:
        if not part["matches"] or part["matches"][0]["part_id"] not in stored:
            continue
        match = part["matches"][0]
        row = stored[match["part_id"]]
        sq = repositories.superquadric_of(row)
        reach = float(np.max(sq.scale)) * 1.2
        offset = np.array([cursor + reach, 0.0, 0.0]) - sq.translation
        cursor += 2 * reach
        name = (
            f"query part {part['index']} <- part {row.id} of {match['object_name']} "
            f"(distance {match['distance']:.3f})"
        )
        data += _scene_of(part_traces(row, part_colour(int(part["index"])), name, offset), "scene2")
        sources = [g for g in stored_grasp_views(row) if g["id"] in used]
        for g in sources:
            g["contacts"] = (np.asarray(g["contacts"]) + offset).tolist()
            g["pose"] = None  # the outline would need the pose moved too; the segment says enough
        text = [f"source grasp {g['id']} of part {row.id}: quality {g['quality']:.2f}" for g in sources]
        data += _scene_of(grasp_traces(sources, f"sources on part {row.id}", text), "scene2")
    return data


def _sources(grasps: Sequence[dict[str, Any]]) -> list[str]:
    labels = []
    for g in grasps:
        head = f"quality {g['quality']:.2f}, width {g['width']:.3f} m, query part {g['query_part']}"
        if g["origin"] == "transferred":
            head += f"; from grasp {g['source_grasp_id']} of stored part {g['source_part_id']}"
        elif g["origin"] == "adapted":
            head += (
                f"; seeded by grasp {g['source_grasp_id']} of stored part {g['source_part_id']}, "
                "landed further from it than a transfer"
            )
        else:
            head += "; planned on the query (too few stored grasps landed on this part)"
        labels.append(head)
    return labels


def _scene_of(traces: list[dict[str, Any]], scene: str) -> list[dict[str, Any]]:
    for trace in traces:
        trace["scene"] = scene
    return traces


def _scene(x: tuple[float, float]) -> dict[str, Any]:
    axis = {"title": {"text": ""}, "showbackground": False, "zeroline": False}
    return {
        "domain": {"x": list(x), "y": [0.0, 1.0]},
        "aspectmode": "data",
        "camera": {"eye": {"x": 1.7, "y": 1.7, "z": 1.1}},
        "xaxis": axis,
        "yaxis": axis,
        "zaxis": axis,
    }


def _layout(title: str, scenes: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": {"text": title},
        "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
        "legend": {"x": 1.0, "xanchor": "right", "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        "paper_bgcolor": "white",
        **scenes,
    }


def _rounded(values: np.ndarray) -> list[float | None]:
    """Floats rounded to 0.1 mm-ish precision for a smaller page; NaN as null (a break in a line)."""
    rounded = np.round(np.asarray(values, dtype=np.float64), 6)
    return [None if np.isnan(v) else float(v) for v in rounded]
