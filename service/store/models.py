"""Tables: objects (with their cleaned mesh and its face labels), their parts (superquadric, occupancy
bits, surface sample, D2), their grasps (in blocks: one packed value per part and write), what is known
of grasps (outcomes of trials), user tags of parts and grasps, and the grasp id counter."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from service.store.packing import decimals_of, poses_of

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = sa.MetaData(naming_convention=NAMING)


class ObjectRow(Base):
    """A stored object: one uploaded mesh, identified by the sha256 of its bytes.

    mesh : the cleaned mesh (uploaded frame) and the part index of each face (-1 for none), packed
           losslessly in one value (service.store.meshpack); null for objects stored before revision
           0003; deferred (loaded only when asked for).
    """

    __tablename__ = "objects"
    # Ids are never reused after a delete (clients keep source_part_id / source_grasp_id).
    __table_args__ = {"sqlite_autoincrement": True}

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200))
    category: Mapped[str | None] = mapped_column(sa.String(100), index=True)
    sha256: Mapped[str] = mapped_column(sa.String(64), unique=True)
    format: Mapped[str] = mapped_column(sa.String(8))
    n_faces: Mapped[int]
    watertight: Mapped[bool]
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    mesh: Mapped[bytes | None] = mapped_column(sa.LargeBinary, deferred=True)

    parts: Mapped[list[PartRow]] = relationship(
        back_populates="object", order_by="PartRow.index", passive_deletes=True, cascade="all, delete-orphan"
    )


class PartRow(Base):
    """One part of a stored object.

    frame              : 12 float64 bytes, world_from_part: the rotation by rows, then the translation
                         (packing.pack_frame)
    occupancy          : gtp.similarity.N_BYTES packed bits used for ranking
    points             : (n, 3) float32 surface sample of the part, n <= packing.STORED_POINTS: named as
                         members of its object's seeded surface sample, drawn again from the kept mesh
                         on read (packing.pack_sampled_points, since revision 0009), or held as LZMA2 of
                         its byte planes (packing.pack_points; zlib before revision 0008); lossless
    shape_distribution : (gtp.similarity.D2_BINS,) D2 histogram of the full sample, as its uint16 pair
                         counts (packing.pack_shape_distribution; the float64 histogram before 0008)
    gripper            : the gripper its grasps were planned for: a preset name, or the custom
                         gripper's JSON (null for grasps stored before v2)
    """

    __tablename__ = "parts"
    __table_args__ = (sa.UniqueConstraint("object_id", "index"), {"sqlite_autoincrement": True})

    id: Mapped[int] = mapped_column(primary_key=True)
    object_id: Mapped[int] = mapped_column(sa.ForeignKey("objects.id", ondelete="CASCADE"), index=True)
    index: Mapped[int]
    e1: Mapped[float] = mapped_column(sa.Float)
    e2: Mapped[float] = mapped_column(sa.Float)
    a1: Mapped[float] = mapped_column(sa.Float)
    a2: Mapped[float] = mapped_column(sa.Float)
    a3: Mapped[float] = mapped_column(sa.Float)
    frame: Mapped[bytes] = mapped_column(sa.LargeBinary)
    n_faces: Mapped[int]
    n_grasps: Mapped[int]
    occupancy: Mapped[bytes] = mapped_column(sa.LargeBinary)
    points: Mapped[bytes] = mapped_column(sa.LargeBinary)
    shape_distribution: Mapped[bytes] = mapped_column(sa.LargeBinary)
    gripper: Mapped[str | None] = mapped_column(sa.Text)

    object: Mapped[ObjectRow] = relationship(back_populates="parts")
    blocks: Mapped[list[GraspBlockRow]] = relationship(
        back_populates="part",
        order_by="GraspBlockRow.first_grasp_id",
        passive_deletes=True,
        cascade="all, delete-orphan",
    )
    tag_rows: Mapped[list[PartTagRow]] = relationship(
        order_by="PartTagRow.tag", passive_deletes=True, cascade="all, delete-orphan"
    )

    @property
    def grasps(self) -> list[StoredGrasp]:
        """The part's stored grasps in id order, with their tags, as the repository that read the part
        loaded them (repositories.get_part, get_parts_with_grasps); an error for a part read without."""
        loaded = self.__dict__.get("_grasps")
        if loaded is None:
            raise AttributeError(f"part {self.id} was read without its grasps")
        return loaded


class GraspBlockRow(Base):
    """Grasps stored together for one part (one ingest, or one import's grasps of the part): their ids
    are first_grasp_id .. first_grasp_id + n_grasps - 1, their records one packed value (packing.pack_block),
    without the normals when they are the kept mesh's face normals (repositories.FaceNormals gives them back).

    own_gripper (the `gripper` column): set only for grasps imported for another gripper than their
    part's were planned for; null means the part's.
    Grasp ids come from the `counters` row 'grasps' and are never reused after a delete (clients keep
    source_grasp_id); outcomes and grasp tags refer to a grasp by its id.
    """

    __tablename__ = "grasp_blocks"

    first_grasp_id: Mapped[int] = mapped_column(primary_key=True, autoincrement=False)
    part_id: Mapped[int] = mapped_column(sa.ForeignKey("parts.id", ondelete="CASCADE"), index=True)
    n_grasps: Mapped[int]
    own_gripper: Mapped[str | None] = mapped_column("gripper", sa.Text)
    data: Mapped[bytes] = mapped_column(sa.LargeBinary)

    part: Mapped[PartRow] = relationship(back_populates="blocks")


class CounterRow(Base):
    """A named counter ('grasps': the last grasp id handed out)."""

    __tablename__ = "counters"

    name: Mapped[str] = mapped_column(sa.String(32), primary_key=True)
    value: Mapped[int] = mapped_column(sa.BigInteger)


@dataclass(frozen=True)
class StoredGrasp:
    """One stored grasp: its id, part, object, record (packing.GRASP_RECORD), gripper label and tags.

    The properties read the record as the columns it replaced did: contacts and normals as 6 floats
    (jaw 1 then jaw 2), pose as 16 floats by rows, None where a grasp stored before v2 has no pose,
    robust quality or clearance. Float32 fields come back as the shortest decimal that is the same
    float32 (0.97, not 0.9700000286).
    """

    id: int
    part_id: int
    object_id: int
    record: np.void
    gripper: str | None
    tags: list[str] = field(default_factory=list)

    @property
    def contacts(self) -> list[float]:
        return self.record["contacts"].ravel().tolist()

    @property
    def normals(self) -> list[float]:
        return _decimals(self.record["normals"])

    @property
    def faces(self) -> list[int]:
        return self.record["faces"].tolist()

    @property
    def width(self) -> float:
        contacts = self.record["contacts"][None]  # (1, 2, 3): the very formula of gtp.grasps.Grasps.width
        return float(np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)[0])

    @property
    def quality(self) -> float:
        return float(self.record["quality"])

    @property
    def pose(self) -> list[float] | None:
        pose = poses_of(np.asarray(self.record).reshape(1))[0]
        return None if np.isnan(pose).any() else pose.ravel().tolist()

    @property
    def robust_quality(self) -> float | None:
        return _value(self.record["robust_quality"])

    @property
    def clearance(self) -> float | None:
        return _value(self.record["clearance"])


def _value(x: np.floating) -> float | None:
    return None if np.isnan(x) else _decimals(x)[0]


def _decimals(values: np.ndarray | np.floating) -> list[float]:
    return decimals_of(np.ravel(values)).tolist()


class OutcomeRow(Base):
    """One trial of a stored grasp: did it hold, who tried it (robot, simulation, a dataset's name)."""

    __tablename__ = "outcomes"
    __table_args__ = {"sqlite_autoincrement": True}

    id: Mapped[int] = mapped_column(primary_key=True)
    grasp_id: Mapped[int] = mapped_column(index=True)
    success: Mapped[bool]
    source: Mapped[str] = mapped_column(sa.String(100))
    note: Mapped[str | None] = mapped_column(sa.Text)
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())


class PartTagRow(Base):
    """A user tag of a stored part ('handle', 'pour', 'avoid'); one row per (part, tag)."""

    __tablename__ = "part_tags"

    part_id: Mapped[int] = mapped_column(sa.ForeignKey("parts.id", ondelete="CASCADE"), primary_key=True)
    tag: Mapped[str] = mapped_column(sa.String(50), primary_key=True)


class GraspTagRow(Base):
    """A user tag of a stored grasp; one row per (grasp, tag)."""

    __tablename__ = "grasp_tags"

    grasp_id: Mapped[int] = mapped_column(primary_key=True, autoincrement=False)
    tag: Mapped[str] = mapped_column(sa.String(50), primary_key=True)


class JobRow(Base):
    """A queued store of one mesh (POST /parts?async=true, `gtp ingest --workers`), run by `gtp worker`.

    state    : queued | running | done | failed
    progress : 0..1, with `message` naming the stage (reading, segmenting, planning, storing)
    mesh     : the uploaded bytes until the job ends (the broker message carries only the id)
    params   : the POST /parts fields (grasps_per_part, mu, gripper, gripper_width)
    problem  : the problem detail {type, title, status, detail} of a failed job
    attempts : deliveries to a worker; above 1 when a worker died mid-job and the job was re-delivered
    """

    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(sa.String(32), primary_key=True)
    sha256: Mapped[str] = mapped_column(sa.String(64), unique=True)
    state: Mapped[str] = mapped_column(sa.String(16), index=True)
    progress: Mapped[float] = mapped_column(sa.Float)
    message: Mapped[str] = mapped_column(sa.String(200))
    name: Mapped[str] = mapped_column(sa.String(200))
    category: Mapped[str | None] = mapped_column(sa.String(100))
    format: Mapped[str] = mapped_column(sa.String(8))
    params: Mapped[dict] = mapped_column(sa.JSON)
    mesh: Mapped[bytes | None] = mapped_column(sa.LargeBinary)
    object_id: Mapped[int | None] = mapped_column(sa.ForeignKey("objects.id", ondelete="SET NULL"))
    problem: Mapped[dict | None] = mapped_column(sa.JSON(none_as_null=True))
    attempts: Mapped[int]
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    updated_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())


class HandRow(Base):
    """A user's hand (POST /grippers): the zip of its URDF and meshes, and the JSON naming its parts.

    spec    : name, base_link, finger_joint, pad_links, open, closed (, max_force, frame)
    sha256  : of the archive and the spec together, so that a process can tell a cached model is current
    """

    __tablename__ = "hands"

    name: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    spec: Mapped[dict] = mapped_column(sa.JSON)
    archive: Mapped[bytes] = mapped_column(sa.LargeBinary, deferred=True)
    sha256: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
