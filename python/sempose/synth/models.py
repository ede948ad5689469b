"""A user's own object models for ``sempose synth --models DIR``.

``DIR`` is a BOP ``models/`` folder (or a dataset root holding one): ``obj_{id:06d}.ply`` in
millimetres and ``models_info.json``; a sibling ``models_eval/`` (BOP's simplified models for the
metrics) is copied along where present. The appearance comes from each model, as the BOP
datasets ship them:

- a UV texture (YCB-V style): a ``comment TextureFile NAME`` line in the PLY header names an image
  next to the PLY, with per-vertex ``texture_u/texture_v`` (or per-face ``texcoord``) coordinates;
- per-vertex colours (LM / LM-O style): ``red/green/blue`` vertex properties;
- neither (T-LESS style): grey, varied per image by the scene's material jitter.

Every model is checked before anything is rendered, and a bad one is refused with a message
naming its file: no faces, a size that looks like metres (diameter below
:data:`MIN_DIAMETER_MM`) or is absurdly large (above ``MAX_DIAMETER_MM``), a texture file that is
missing or unreadable, a texture without coordinates, PLY files and ``models_info.json`` ids that
do not match. Meshes need not be watertight: visibility comes from the rendered depth, open
meshes are rendered double-sided (their inside shows through holes), the collision test uses
convex hulls, and rest poses are computed on the convex hull.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.data.bop import BopDataset
from sempose.data.bop.models_info import MAX_DIAMETER_MM
from sempose.errors import DatasetError, InvalidInputError

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

#: Smallest accepted model diameter (mm): smaller ones are taken for models in metres.
MIN_DIAMETER_MM = 5.0
#: Grey of models that have neither a texture nor vertex colours (before material jitter).
PLAIN_GREY = 0.7
_PLY_NAME = re.compile(r"obj_(\d{6})\.ply")


@dataclass
class UserModel:
    """One model ready for the renderer: arrays as :meth:`sempose.render.Renderer.from_arrays`
    takes them (``uvs`` and ``texture`` only for a textured model)."""

    obj_id: int
    path: Path
    mesh: Any
    vertices: F64
    faces: npt.NDArray[np.int64]
    colors: F64
    normals: F64
    uvs: F64 | None
    texture: U8 | None
    texture_path: Path | None
    #: ``"texture"``, ``"vertex"`` (vertex colours) or ``"plain"`` (grey).
    appearance: str
    diameter: float
    #: Not watertight: rendered double-sided (an open surface shows its inside).
    open_surface: bool

    @property
    def arrays(self) -> tuple[Any, ...]:
        """``(vertices, faces, colors, normals, uvs, texture, double_sided)``."""
        return (
            self.vertices,
            self.faces,
            self.colors,
            self.normals,
            self.uvs,
            self.texture,
            self.open_surface,
        )


@dataclass
class UserModels:
    """The models of a ``--models`` folder (sorted by id) and where they came from."""

    models_dir: Path
    eval_dir: Path | None
    info: dict[int, dict[str, Any]]
    models: list[UserModel]

    @property
    def obj_ids(self) -> list[int]:
        return [m.obj_id for m in self.models]


def resolve_models_dir(folder: str | Path) -> Path:
    """``folder`` if it holds ``models_info.json``, else its ``models/`` sub-folder if that does."""
    d = Path(folder)
    if not d.is_dir():
        raise InvalidInputError(f"--models {d}: not a folder")
    if (d / "models_info.json").is_file():
        return d
    if (d / "models" / "models_info.json").is_file():
        return d / "models"
    raise InvalidInputError(
        f"--models {d}: no models_info.json (expected a BOP models/ folder with obj_NNNNNN.ply "
        "files in mm and models_info.json)"
    )


def ply_texture_file(path: Path) -> str | None:
    """The ``comment TextureFile NAME`` of a PLY header (bop_toolkit's convention), or ``None``."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise DatasetError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    for line in head[:end].decode("latin-1").splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and parts[0] == "comment" and parts[1].lower() == "texturefile":
            return parts[2].strip()
    return None


def read_texture(path: Path, ply: Path) -> U8:
    """``(H, W, 3)`` uint8 RGB of a texture image (read with OpenCV from its bytes)."""
    import cv2

    if not path.is_file():
        raise DatasetError(f"{ply}: texture file {path.name} not found (looked for {path})")
    data = np.frombuffer(path.read_bytes(), np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise DatasetError(f"{ply}: texture file {path} is not a readable image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _smooth_normals(v: F64, f: npt.NDArray[np.int64]) -> F64:
    """Vertex normals of the mesh with coincident vertices merged (so that UV seams, where a
    textured mesh's vertices are split, shade smoothly)."""
    import trimesh

    _, first, inverse = np.unique(np.round(v, 6), axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    merged = trimesh.Trimesh(v[first], inverse[f], process=False)
    n = np.asarray(merged.vertex_normals, np.float64)[inverse]
    return np.ascontiguousarray(n)


def load_model(path: Path, obj_id: int) -> UserModel:
    """Reads and checks one model file (see the module docstring)."""
    import trimesh

    tex_name = ply_texture_file(path)
    tex_path = None if tex_name is None else path.parent / tex_name
    texture = None if tex_path is None else read_texture(tex_path, path)
    try:
        mesh = trimesh.load(str(path), process=False, force=None, skip_materials=True)
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise DatasetError(f"{path}: cannot read PLY: {exc}") from None
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
    if not isinstance(mesh, trimesh.Trimesh) or len(faces) == 0:
        raise DatasetError(
            f"{path}: the model has no faces (a point cloud?); the renderer needs a triangle mesh"
        )
    v = np.ascontiguousarray(mesh.vertices, np.float64)
    if not np.isfinite(v).all():
        raise DatasetError(f"{path}: vertices contain NaN or Inf")
    diameter = float(np.linalg.norm(np.ptp(v, axis=0)))  # bounding-box diagonal >= diameter
    if diameter < MIN_DIAMETER_MM:
        raise DatasetError(
            f"{path}: the model is {diameter:.4g} mm across; BOP models are in millimetres, this "
            "one looks like metres (scale it by 1000)"
        )
    if diameter > MAX_DIAMETER_MM:
        raise DatasetError(
            f"{path}: the model is {diameter:.4g} mm across, more than {MAX_DIAMETER_MM:g} mm; "
            "check its units (BOP models are in millimetres)"
        )
    uvs = None
    if texture is not None:
        uv = getattr(mesh.visual, "uv", None)
        if uv is None or len(uv) != len(v):
            raise DatasetError(
                f"{path}: names texture file {tex_name} but has no texture coordinates "
                "(vertex texture_u/texture_v or face texcoord)"
            )
        uvs = np.ascontiguousarray(uv, np.float64)
        if not np.isfinite(uvs).all():
            raise DatasetError(f"{path}: texture coordinates contain NaN or Inf")
    visual = mesh.visual
    vc = getattr(visual, "vertex_colors", None) if getattr(visual, "kind", None) == "vertex" else None
    if texture is not None:
        appearance = "texture"
        colors = np.full((len(v), 3), PLAIN_GREY)
    elif vc is not None and len(vc) == len(v):
        appearance = "vertex"
        colors = np.ascontiguousarray(np.asarray(vc)[:, :3], np.float64) / 255.0
    else:
        appearance = "plain"
        colors = np.full((len(v), 3), PLAIN_GREY)
    with open(path, "rb") as fh:
        has_normals = re.search(rb"property \w+ nx\b", fh.read(1 << 16).split(b"end_header")[0]) is not None
    if has_normals:
        normals = np.ascontiguousarray(mesh.vertex_normals, np.float64)
    else:
        normals = _smooth_normals(v, faces)
    return UserModel(
        obj_id=obj_id,
        path=path,
        mesh=mesh,
        vertices=v,
        faces=np.ascontiguousarray(faces),
        colors=np.ascontiguousarray(colors),
        normals=normals,
        uvs=uvs,
        texture=texture,
        texture_path=tex_path,
        appearance=appearance,
        diameter=diameter,
        open_surface=not mesh.is_watertight,
    )


def load_models(folder: str | Path, object_ids: list[int] | tuple[int, ...] | None = None) -> UserModels:
    """Reads the models of a BOP ``models/`` folder (all of ``models_info.json``, or exactly
    ``object_ids``) and checks each one."""
    d = resolve_models_dir(folder)
    info_path = d / "models_info.json"
    info = BopDataset(d.parent, models_dir=d.name).models_info
    files = {int(m.group(1)): p for p in sorted(d.glob("obj_*.ply")) if (m := _PLY_NAME.fullmatch(p.name))}
    stray = sorted(set(files) - set(info))
    if stray:
        raise DatasetError(
            f"{files[stray[0]]}: obj_id {stray[0]} is missing from {info_path} (ids there: "
            f"{sorted(info)}); add its entry (diameter, min_*, size_* in mm)"
        )
    ids = sorted(info) if object_ids is None else sorted(int(i) for i in object_ids)
    unknown = [i for i in ids if i not in info]
    if unknown:
        raise InvalidInputError(
            f"--object-ids: {unknown} are missing from {info_path} (ids there: {sorted(info)})"
        )
    missing = [i for i in ids if i not in files]
    if missing:
        raise DatasetError(
            f"{d / f'obj_{missing[0]:06d}.ply'}: model file not found (obj_id {missing[0]} is in {info_path})"
        )
    if not ids:
        raise DatasetError(f"{info_path}: lists no objects")
    models = [load_model(files[i], i) for i in ids]
    eval_dir = d.parent / "models_eval"
    return UserModels(
        models_dir=d,
        eval_dir=eval_dir if (eval_dir / "models_info.json").is_file() else None,
        info={i: info[i] for i in ids},
        models=models,
    )


def copy_models(models: UserModels, out_root: Path) -> None:
    """Copies the selected models (PLY and texture files as they are) and their
    ``models_info.json`` entries to ``out_root/models``, and ``models_eval/`` where present."""
    import json
    import shutil

    from sempose.data.bop import atomic_write_text

    for sub, src in (("models", models.models_dir), ("models_eval", models.eval_dir)):
        if src is None:
            continue
        dst = out_root / sub
        dst.mkdir(parents=True, exist_ok=True)
        src_info = models.info
        if sub == "models_eval":
            src_info = BopDataset(src.parent, models_dir=src.name).models_info
        keep = {i: src_info[i] for i in models.obj_ids if i in src_info}
        for i in keep:
            ply = src / f"obj_{i:06d}.ply"
            if not ply.is_file():
                continue
            shutil.copyfile(ply, dst / ply.name)
            tex = ply_texture_file(ply)
            if tex is not None and (src / tex).is_file():
                (dst / tex).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src / tex, dst / tex)
        text = json.dumps({str(k): v for k, v in sorted(keep.items())}, indent=2)
        atomic_write_text(dst / "models_info.json", text + "\n")


def write_ply(
    path: str | Path,
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    colors: npt.ArrayLike | None = None,
    uvs: npt.ArrayLike | None = None,
    texture_file: str | None = None,
    normals: npt.ArrayLike | None = None,
) -> Path:
    """Writes a binary little-endian PLY as the BOP models come: ``x y z`` (mm), optional
    ``nx ny nz``, ``red green blue`` (``colors (V, 3)`` uint8) and ``texture_u texture_v``
    (``uvs (V, 2)``) with a ``comment TextureFile`` header line naming ``texture_file``."""
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int32)
    fields: list[tuple[str, str]] = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    cols: list[npt.NDArray[Any]] = [v[:, 0], v[:, 1], v[:, 2]]
    if normals is not None:
        n = np.asarray(normals, np.float32)
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
        cols += [n[:, 0], n[:, 1], n[:, 2]]
    if colors is not None:
        c = np.asarray(colors, np.uint8)
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        cols += [c[:, 0], c[:, 1], c[:, 2]]
    if uvs is not None:
        uv = np.asarray(uvs, np.float32)
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
        cols += [uv[:, 0], uv[:, 1]]
    vert = np.empty(len(v), dtype=fields)
    for (name, _), col in zip(fields, cols, strict=True):
        vert[name] = col
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, f
    types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0"]
    if texture_file is not None:
        header.append(f"comment TextureFile {texture_file}")
    header.append(f"element vertex {len(v)}")
    header += [f"property {types[t]} {name}" for name, t in fields]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(("\n".join(header) + "\n").encode() + vert.tobytes() + face.tobytes())
    return out


__all__ = [
    "MIN_DIAMETER_MM",
    "UserModel",
    "UserModels",
    "copy_models",
    "load_model",
    "load_models",
    "resolve_models_dir",
    "write_ply",
]
