"""Settings for `embody serve`: one pydantic-settings `Settings`, read from flags and the environment.

Every field can be set as `EMBODY_<NAME>` (for example `EMBODY_API_TOKEN`, `EMBODY_PORT`, `EMBODY_SMOOTHING`).
"""

from __future__ import annotations

import ipaddress
import math
from pathlib import Path
from typing import Final, Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.core import paths


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_bounds(text: str, what: str) -> tuple[float, ...]:
    """'0.2' or '0.2,0.2,0.3,...': positive finite numbers (`ValueError` naming `what` otherwise)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not numbers separated by commas") from None
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{what}: every bound must be a positive number, got {text!r}")
    return values


#: Other spellings of a setting's flag on `embody serve`, by field name (`--token` for `--api-token`).
FLAG_ALIASES: Final[dict[str, list[str]]] = {"api_token": ["--token"]}


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="EMBODY_", extra="ignore")

    host: str = Field("127.0.0.1", description="bind address; beyond loopback an API token is required")
    port: int = Field(8000, ge=0, le=65535, description="HTTP/WebSocket port")
    viser_port: int = Field(8080, ge=0, le=65535, description="the 3D scene's port")
    #: Tests of the service alone switch it off.
    viser: bool = Field(True, description="start the Viser scene (the console); --no-viser: headless service")
    model: Path | None = Field(None, description="bundle to activate at start (unset: models/default.safetensors)")
    robot: str = Field("gen3", description="robot description (app.robots.description lists them)")
    driver: str = Field("sim", description="the arm: sim (kinematic, SimGen3), mujoco (physics, MujocoGen3) or "
                        "ros2 (a real arm behind ros2_kortex, Ros2Arm); "
                        "app.robots.factory lists the kinds")
    robot_visual: Literal["mesh", "primitive"] = Field(
        "mesh", description="how the console draws the arm: mesh (Kinova's meshes) or primitive (cylinders)")
    pipeline: Literal["vae", "baseline"] = Field(
        "vae", description="vae: mapper + VAE decoder (the paper's method); baseline: the direct network")
    demo: bool = Field(False, description="start the looping synthetic operator (profile 1) on /ws/operator")
    api_token: str | None = Field(None, description="required when bound beyond loopback; on loopback too when set "
                                  "(a shared machine, several users)")
    allowed_hosts: str = Field(
        "", description="comma-separated Host names the service answers to beyond loopback names and the bound host "
        "(a reverse proxy's public name); '*': any (no DNS-rebinding protection)")
    allowed_origins: str = Field(
        "", description="comma-separated browser origins beyond the service's own whose pages may use its sockets and "
        "routes (a reverse proxy's, e.g. https://robot.lab.example); '*': any")

    # safety
    watchdog_timeout: float = Field(0.2, gt=0, le=5.0, description="s without a frame before the robot holds")
    position_margin: float = Field(0.035, ge=0, le=0.5, description="rad kept inside each joint limit")
    velocity_scale: float = Field(1.0, gt=0, le=1.0, description="fraction of the arm's velocity limits")
    control_rate_hz: float = Field(250.0, gt=0, le=2000, description="simulated arm's control loop (mujoco: how "
                                   "often its physics thread wakes; the physics itself steps at 1 kHz)")
    collision: bool = Field(True, description="check self-collision, the workcell and singularities on every "
                            "command (app/robots/collision_guard.py)")
    collision_self_threshold: float = Field(0.01, gt=0, le=0.05, description="m: self pairs slow down below this")
    collision_scene_threshold: float = Field(0.02, gt=0, le=0.05, description="m: arm against the workcell")
    singularity_slowdown: float = Field(17.0, ge=1.0, description="tool Jacobian condition number: slow down")
    singularity_stop: float = Field(30.0, ge=1.0, description="condition number the arm holds before")
    scene: Path | None = Field(None, description="workcell file (JSON, app/robots/workcell.py): loaded at start "
                               "when it exists, written atomically by PUT /api/scene; default: built-in scene")

    # the real arm over ROS 2 (--driver ros2, app/robots/ros2_driver.py; `embody robot ros2` stands in for it):
    # ros2_kortex's defaults, docs/real_arm.md
    ros2_domain_id: int | None = Field(None, ge=0, le=232, description="ROS 2 domain (unset: ROS_DOMAIN_ID, "
                                       "else 0)")
    ros2_namespace: str = Field("/", description="the namespace relative topic names resolve in, as a node's "
                                "(e.g. /arm1 for a namespaced ros2_control); absolute names ignore it")
    ros2_command_topic: str = Field("joint_trajectory_controller/joint_trajectory", description="the trajectory "
                                    "controller's topic (trajectory_msgs/JointTrajectory, one point per tick)")
    ros2_state_topic: str = Field("joint_states", description="the joint state broadcaster's topic "
                                  "(sensor_msgs/JointState)")
    ros2_joint_prefix: str = Field("", description="what ros2_kortex's prefix:= put before joint_1..joint_7")
    ros2_state_reliability: Literal["reliable", "best_effort"] = Field(
        "reliable", description="the /joint_states reader's reliability (either matches the broadcaster's "
        "reliable writer; best_effort never waits for a repair)")
    ros2_history_depth: int = Field(1, ge=1, le=1000, description="messages kept per topic (keep last; 1: "
                                    "ROS 2's system default under Cyclone DDS, what ros2_control uses)")
    ros2_stale_timeout: float = Field(0.1, gt=0, le=5.0, description="s: /joint_states older than this stops "
                                      "every command until a reset")
    ros2_following_error: str = Field(
        "0.5", description="rad: the largest |measured - commanded| before the e-stop latches; one value for "
        "every joint or one per joint, comma-separated")
    ros2_time_from_start_ticks: float = Field(1.0, ge=1.0, le=2.0, description="each point's time_from_start, "
                                              "in ticks of the servo loop")
    ros2_loopback: bool = Field(False, description="Cyclone DDS on 127.0.0.1 only (the shipped "
                                "app/ros2/cyclonedds-loopback.xml) instead of CYCLONEDDS_URI's network: the "
                                "stand-in robot on this machine")
    ros2_publish: bool = Field(False, description="publish the arm live on ROS 2 while serving: "
                               "sensor_msgs/JointState on joint_states every servo tick and the URDF latched on "
                               "robot_description (in ros2_namespace), for RViz and Foxglove; not with --driver "
                               "ros2, whose arm publishes its own")

    # input limits
    max_message_bytes: int = Field(4096, ge=256, description="larger operator messages are refused")
    ws_compression: bool = Field(
        False, description="offer permessage-deflate on the WebSockets; off: messages of a few hundred bytes gain "
        "little from it")
    event_loop: Literal["auto", "uvloop", "asyncio"] = Field(
        "auto", description="the web process's event loop: auto takes uvloop where it is installed (a "
        "dependency off Windows), else asyncio's")
    realtime: bool = Field(
        True, description="run the servo loop's process at SCHED_FIFO priority (else nice -10) where the system "
        "permits it; refused: one warning, ordinary priority (app/core/realtime.py); --no-realtime: never ask")
    servo_rate: float | None = Field(
        None, gt=0, le=4000, description="Hz: the servo loop's fixed tick rate (unset: the driver's own, e.g. 250 "
        "for sim, 1000 for mujoco)")
    max_frame_rate_hz: float = Field(2000.0, gt=0, description="frames beyond this rate are refused (flood)")
    subscriber_queue: int = Field(256, ge=1, description="messages a slow /ws/robot subscriber may fall behind")

    # smoothing of jittery IMU input (off by default): the One Euro filter
    smoothing: Literal["none", "one_euro"] = Field("none", description="filter jittery IMU input")
    one_euro_min_cutoff: float = Field(1.5, gt=0, description="Hz; lower: smoother when still")
    one_euro_beta: float = Field(0.05, ge=0, description="speed coefficient; higher: less lag when moving")

    # storage
    models_dir: Path = Field(default_factory=paths.models_dir, description="where bundles are stored")
    recordings_dir: Path = Field(default_factory=paths.recordings_dir, description="where recordings are stored")
    max_upload_bytes: int = Field(20_000_000, ge=1024, description="largest bundle upload accepted")

    @model_validator(mode="after")
    def _token_beyond_loopback(self) -> Settings:
        if not is_loopback(self.host) and not self.api_token:
            raise ValueError(
                f"refusing to bind {self.host}: beyond loopback an API token is required "
                "(--token or EMBODY_API_TOKEN); every route but GET /api/health then requires it"
            )
        return self

    @model_validator(mode="after")
    def _singularity_thresholds_in_order(self) -> Settings:
        if not self.singularity_slowdown < self.singularity_stop:
            raise ValueError(f"singularity_slowdown ({self.singularity_slowdown}) must be below singularity_stop "
                             f"({self.singularity_stop})")
        return self

    @model_validator(mode="after")
    def _following_error_bounds(self) -> Settings:
        parse_bounds(self.ros2_following_error, "ros2_following_error")
        return self

    @model_validator(mode="after")
    def _publish_not_over_the_real_arm(self) -> Settings:
        if self.ros2_publish and self.driver == "ros2":
            raise ValueError("--ros2-publish with --driver ros2: the arm behind ros2_kortex already publishes "
                             "joint_states and robot_description, and embody reads its own joint_states from "
                             "that topic; publish only a simulated arm (--driver sim or mujoco)")
        return self

    def model_path(self) -> Path:
        return Path(self.model) if self.model else self.models_dir / "default.safetensors"
