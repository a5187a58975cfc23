"""Settings from the environment (prefix GTP_), with defaults that work on a fresh machine."""

from __future__ import annotations

import os
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every setting of the service; each is read from the environment variable GTP_<NAME>."""

    model_config = SettingsConfigDict(env_prefix="GTP_", extra="ignore")

    database_url: str = Field(
        "sqlite:///./gtp.db",
        description="SQLAlchemy URL: sqlite:///path.db (default, a file in the working folder) "
        "or postgresql+psycopg://user:password@host:port/dbname",
    )
    api_key: str | None = Field(
        None,
        description="When set, writes (POST /parts, DELETE /objects/{id}) need 'Authorization: Bearer <key>'",
    )
    max_upload_bytes: int = Field(
        50_000_000, gt=0, description="Largest accepted mesh upload, in bytes (413 above)"
    )
    max_faces: int = Field(
        200_000, gt=0, description="Largest accepted face count of an uploaded mesh (422 above)"
    )
    max_vertices: int = Field(
        1_000_000,
        gt=0,
        description="Largest vertex count an uploaded mesh may declare or hold (OBJ lines, PLY and OFF "
        "headers, glTF accessors), checked before the vertices are read (422 above)",
    )
    max_glb_nodes: int = Field(
        50_000, gt=0, description="Largest count of scene nodes a .glb may declare, checked before parsing"
    )
    max_glb_accessors: int = Field(
        20_000,
        gt=0,
        description="Largest count of accessors, buffer views or meshes a .glb may declare, checked "
        "before parsing",
    )
    max_glb_json_bytes: int = Field(
        10_000_000,
        gt=0,
        description="Largest JSON chunk (nodes, meshes, accessors) of a .glb, checked before parsing",
    )
    max_glb_buffers: int = Field(
        100, gt=0, description="Largest count of buffers a .glb may declare, checked before parsing"
    )
    max_obj_groups: int = Field(
        2_000,
        gt=0,
        description="Largest count of material and group lines (usemtl, g, o) in an .obj; the parser "
        "slows down with the square of their count",
    )
    parse_in_helper: bool = Field(
        True,
        description="Read uploaded mesh files in helper processes (one per heavy request at most), each "
        "within the request's time budget and GTP_PARSE_MEMORY_BYTES, killed and replaced when one "
        "passes either; false reads them in the server process",
    )
    parse_memory_bytes: int = Field(
        1_000_000_000,
        ge=100_000_000,
        description="Memory (address space) a mesh-reading helper process may take beyond its resting "
        "size while it reads one file; a file that needs more is refused (413)",
    )
    max_json_bytes: int = Field(
        16_000_000,
        gt=0,
        description="Largest JSON a request may send in a field or file (poses, grasps JSON; 413 above)",
    )
    max_json_depth: int = Field(
        32, ge=4, le=200, description="Deepest nesting of arrays and objects in any JSON a request sends"
    )
    max_json_number_chars: int = Field(
        100, ge=20, description="Longest number literal (digits, sign, point, exponent) in request JSON"
    )
    seed: int = Field(
        0, description="Seed of every random step (segmentation, grasp sampling): same input, same output"
    )
    mesh_cache_faces: int = Field(
        100_000,
        ge=0,
        description="Faces of query meshes, in all, whose segmentation and ray/collision structures are "
        "kept for the next request with the same geometry (least recently used dropped first; 0 keeps none)",
    )
    helper_faces: int = Field(
        40_000,
        ge=0,
        description="Query meshes of this many faces or more are segmented in a helper process (one per "
        "server process, started by the first such mesh) while the request builds their ray and collision "
        "structures; same output, less waiting on large scans; 0 never starts it",
    )
    grasps_per_part: int = Field(
        64, ge=0, le=1024, description="Default grasps stored per part by POST /parts"
    )
    sqlite_busy_timeout_ms: int = Field(
        30_000, ge=0, description="How long a SQLite writer waits for the write lock before failing"
    )
    postgres_lock_timeout_ms: int = Field(
        30_000, ge=0, description="How long a Postgres writer waits for a row or table lock before failing"
    )
    workers: int = Field(
        default_factory=lambda: os.cpu_count() or 1,
        ge=1,
        le=32,
        description="Heavy requests (POST /parts, /segment, /grasps, /transfer) computed at once; "
        "default one per core",
    )
    max_queue: int = Field(
        default_factory=lambda: os.cpu_count() or 1,
        ge=0,
        le=64,
        description="Heavy requests allowed to wait for a worker; beyond it they get 503 with Retry-After",
    )
    request_timeout_s: float = Field(
        60.0,
        gt=0,
        description="Time budget of a heavy request, waiting included; past it the work stops with 503",
    )
    protect: Literal["writes", "all"] = Field(
        "writes",
        description="With GTP_API_KEY set: 'writes' protects POST /parts and DELETE; 'all' also the "
        "compute endpoints POST /segment, /grasps, /transfer",
    )
    db_pool_timeout_s: float = Field(
        10.0, gt=0, description="How long a request waits for a free database connection (503 after)"
    )
    health_timeout_s: float = Field(
        2.0, gt=0, description="Longest /health waits for the database before it answers degraded"
    )
    prior: Literal["learned", "robust_quality"] = Field(
        "learned",
        description="Prior mean of a transferred grasp's predicted success: 'learned', the success model the "
        "stored trials teach (service.app.success_model; robust quality until 50 tried grasps on 2 objects), "
        "or 'robust_quality', each grasp's robust quality on the query",
    )
    simulate: bool = Field(
        False,
        description="Storing an object (POST /parts, gtp demo, gtp ingest) also runs a physics trial of each "
        "new grasp and records each result as an outcome (source 'simulation'; needs the sim extra)",
    )
    simulate_trials: int = Field(
        1,
        ge=1,
        description="With GTP_SIMULATE: shake tests per new grasp, one outcome each; more than 1 needs "
        "GTP_SIMULATE_POSE_NOISE_MM or _DEG (a noiseless trial is deterministic); each costs about 0.1 s",
    )
    simulate_pose_noise_mm: float = Field(
        0.0, ge=0, description="With GTP_SIMULATE: std of the execution noise of each trial, millimetres"
    )
    simulate_pose_noise_deg: float = Field(
        0.0, ge=0, description="With GTP_SIMULATE: std of the execution noise of each trial, degrees"
    )
    simulate_engine: Literal["mujoco", "pybullet"] | None = Field(
        None,
        description="Physics engine of the trials (GTP_SIMULATE, gtp simulate, POST /grasps/simulate when "
        "the request names none); unset: mujoco where it has a model of the hand (franka), else pybullet",
    )
    broker_url: str | None = Field(
        None,
        description="Broker of the job queue (POST /parts?async=true, gtp worker, gtp ingest --workers), "
        "e.g. redis://127.0.0.1:6379/0; unset: async requests are answered 503 (queue not configured)",
    )
    queue_name: str = Field(
        "gtp",
        min_length=1,
        max_length=100,
        description="Broker queue the jobs go through; servers and workers of one deployment share it",
    )
    broker_timeout_s: float = Field(
        1.5,
        gt=0,
        le=30,
        description="Longest a request waits for the broker to accept a job (connecting and publishing); "
        "past it the request is answered 503 with nothing queued",
    )
    job_redelivery_s: float = Field(
        600.0,
        gt=0,
        description="A job whose worker vanished (kill -9, machine lost) is handed to another worker after "
        "this many seconds; keep it above the longest job (a job redelivered early is computed twice, "
        "stored once)",
    )
    auto_migrate: bool = Field(True, description="`gtp serve` applies pending migrations before serving")
    log_level: str = Field("info", description="Log level of the server: debug, info, warning, error")

    @model_validator(mode="after")
    def _trials_need_noise(self) -> Settings:
        if (
            self.simulate_trials > 1
            and self.simulate_pose_noise_mm == 0
            and self.simulate_pose_noise_deg == 0
        ):
            raise ValueError(
                "GTP_SIMULATE_TRIALS above 1 needs GTP_SIMULATE_POSE_NOISE_MM or _DEG above 0: "
                "noiseless trials would repeat one deterministic trial"
            )
        return self
