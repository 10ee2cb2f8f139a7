"""The configuration of a recorded run, stored in its bag so the bag can be recomputed later.

``orthosis bringup --record`` puts the body, gait, mechanism and device YAML texts the nodes
loaded and the node parameters into the bag's rosbag2 ``custom_data`` (``metadata.yaml`` and the
MCAP ``rosbag2`` metadata record). The configs in ``config/`` change as the model is refined; a
bag recomputed with other configs gives other torques, so replay tests and ``orthosis reprocess``
use the bag's own copies when it has them.

The device (the orthosis's own parts, ``config/device.yaml``) is recorded as its YAML text, or
as the word ``none`` when the run left the orthosis's mass out (``device_file: none``). Bags
recorded before the device was recorded carry no entry: they are recomputed on the bare body,
and :attr:`RunConfig.device_note` says so (for a bag that ran with the device that is about
8 N m low at the peak knee torque; the sample bag ran without it).
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import os
from pathlib import Path
import subprocess
from typing import Any

import yaml

from ..ros.paths import CROUCH_GAIT_FILE, RUN_GAIT_FILE

__all__ = ["RunConfig", "CONFIG_FILES", "DEVICE_FILE", "run_custom_data", "load_run_config",
           "bag_custom_data"]

#: custom_data key -> default file in config/ (every recorded run has these three: the files
#: the nodes load when given none)
CONFIG_FILES = {"body": "body.yaml", "gait": RUN_GAIT_FILE,
                "mechanism": "mechanism_paper.yaml"}
#: the gait a bag without its configs is recomputed on (:func:`load_run_config`)
UNRECORDED_GAIT_FILE = CROUCH_GAIT_FILE
#: the device's default file in config/; its custom_data entry is optional (older bags lack it)
DEVICE_FILE = "device.yaml"
_PREFIX = "orthosis/"


def _load(text: str) -> Any:
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # noqa: S506


def _git_commit(repo: Path) -> str:
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--",
                                "orthosis_ros", "config"], capture_output=True, text=True,
                               timeout=5).stdout.strip()
        return out.stdout.strip() + (" (with uncommitted changes)" if dirty else "") \
            if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def run_custom_data(files: dict[str, str], parameters: dict[str, dict[str, Any]],
                    params_file: str | None = None) -> dict[str, str]:
    """custom_data entries for a run: each config file's text, the params file's text and the
    parameter overrides given on top of it (JSON, node name -> overrides). ``files["device"]``
    may be ``none`` (:data:`orthosis_ros.core.device.NO_DEVICE`): recorded as that word."""
    from ..core.device import NO_DEVICE, is_no_device

    data = {f"{_PREFIX}{key}.yaml": NO_DEVICE if key == "device" and is_no_device(path)
            else Path(path).read_text(encoding="utf-8")
            for key, path in files.items()}
    data[f"{_PREFIX}parameters.json"] = json.dumps(parameters, sort_keys=True)
    if params_file is not None:
        data[f"{_PREFIX}params_file.yaml"] = Path(params_file).read_text(encoding="utf-8")
    commit = _git_commit(Path(__file__).resolve().parents[1])
    if commit:
        data[f"{_PREFIX}git_commit"] = commit
    return data


def bag_custom_data(bag_path: str | os.PathLike) -> dict[str, str]:
    """A bag's rosbag2 custom_data (from metadata.yaml; {} when there is none)."""
    meta = Path(bag_path) / "metadata.yaml"
    if not meta.is_file():
        return {}
    info = _load(meta.read_text("utf-8")).get("rosbag2_bagfile_information", {})
    return dict(info.get("custom_data") or {})


@dataclass(frozen=True)
class RunConfig:
    """Config texts and parameters of a run; ``from_bag`` says whether they came from the bag."""

    texts: dict[str, str]  # "body"/"gait"/"mechanism"[/"device"] -> YAML text ("none": no device)
    parameters: dict[str, dict[str, Any]]  # node name -> parameter overrides
    from_bag: bool
    params_yaml: str = ""  # the ros2 params file of the run

    def node_parameters(self, node: str) -> dict[str, Any]:
        """A node's parameters in the run: its params-file section, then the overrides."""
        data = _load(self.params_yaml) if self.params_yaml else {}
        out = dict(((data or {}).get(node) or {}).get("ros__parameters") or {})
        out.update(self.parameters.get(node, {}))
        return out

    @property
    def device_recorded(self) -> bool:
        """Whether the run says which device it wore (its YAML or ``none``)."""
        return "device" in self.texts

    @property
    def device_note(self) -> str:
        """One line on the device the models below wear, for a command's summary."""
        from ..core.device import is_no_device

        if not self.device_recorded:
            return ("the bag does not record the device: recomputed without the orthosis's mass "
                    "(the bare body)")
        if is_no_device(self.texts["device"]):
            return "the run left the orthosis's mass out (device_file none): the bare body"
        return "with the orthosis's own mass (the run's device file)"

    def write(self, folder: str | os.PathLike) -> dict[str, str]:
        """Write the YAML files into ``folder``; returns key -> path (for the nodes' *_file).

        A run without the device gives ``"device": "none"`` (no file), and a bag that does not
        record it gives ``"none"`` too: the nodes then run as that bag's model is recomputed."""
        from ..core.device import NO_DEVICE, is_no_device

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        paths = {"device": NO_DEVICE}
        for key, text in self.texts.items():
            if key == "device" and is_no_device(text):
                continue
            paths[key] = str(folder / f"{key}.yaml")
            Path(paths[key]).write_text(text, encoding="utf-8")
        return paths

    def device(self):
        """The run's :class:`~orthosis_ros.core.device.DeviceSpec`, or None (no device, or not
        recorded: see :attr:`device_note`)."""
        from ..core.device import device_from_mapping, is_no_device

        text = self.texts.get("device")
        if text is None or is_no_device(text):
            return None
        try:
            return device_from_mapping(_load(text) or {})
        except ValueError as exc:
            raise ValueError(f"the run's device config: {exc}") from None

    def models(self):
        """(body, gait, mechanism) loaded from the texts, the gait at the run's cycle time; the
        body wears the run's device (:func:`~orthosis_ros.core.device.dressed_body`), as the
        nodes' models did."""
        from ..core import fourbar as fb
        from ..core.body import body_from_mapping
        from ..core.device import dressed_body
        from ..core.gait import gait_from_mapping

        cycle = self.parameters.get("gait_phase", {}).get("cycle_time_s")
        mech = fb.from_mapping(_load(self.texts["mechanism"]))
        body = dressed_body(body_from_mapping(_load(self.texts["body"])), self.device(), mech)
        return (body, gait_from_mapping(_load(self.texts["gait"]), cycle_time_s=cycle), mech)


def load_run_config(bag_path: str | os.PathLike | None) -> RunConfig:
    """The run configuration stored in a bag, or config/'s defaults when the bag has none."""
    from ..ros.paths import config_path

    data = bag_custom_data(bag_path) if bag_path is not None and Path(bag_path).is_dir() else {}
    keys = [f"{_PREFIX}{k}.yaml" for k in CONFIG_FILES]
    if all(k in data for k in keys):
        params = json.loads(data.get(f"{_PREFIX}parameters.json", "{}"))
        texts = {k: data[f"{_PREFIX}{k}.yaml"] for k in CONFIG_FILES}
        if f"{_PREFIX}device.yaml" in data:
            texts["device"] = data[f"{_PREFIX}device.yaml"]
        return RunConfig(texts, params, True, data.get(f"{_PREFIX}params_file.yaml", ""))
    # no run configuration in the bag: config/'s defaults, as the nodes load them today, but the
    # gait such a bag ran: bags were recorded without their configs only before the sample bag
    # (1a7d823), when every run ran the paper-contact crouch gait (the nodes' default until
    # session 10), not today's run default
    files = dict(CONFIG_FILES, gait=UNRECORDED_GAIT_FILE)
    texts = {k: Path(config_path(f)).read_text(encoding="utf-8") for k, f in files.items()}
    texts["device"] = Path(config_path(DEVICE_FILE)).read_text(encoding="utf-8")
    return RunConfig(texts, {}, False)
