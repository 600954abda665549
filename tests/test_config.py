"""Settings: every one in exactly one group and in the README's table, and parsed by its declared type."""

from dataclasses import fields
from pathlib import Path

import pytest

from server.config import ENV_PREFIX, GROUPS, Settings

REPO = Path(__file__).resolve().parents[1]


def test_every_setting_is_in_one_group_and_in_the_readme_table():
    names = [f.name for f in fields(Settings)]
    grouped = [name for group in GROUPS.values() for name in group]
    assert sorted(grouped) == sorted(names), set(grouped) ^ set(names)
    readme = (REPO / "README.md").read_text()
    missing = [name for name in names if f"`{ENV_PREFIX}{name.upper()}`" not in readme]
    assert not missing, f"settings missing from the README's table: {missing}"


def test_values_are_parsed_by_their_type():
    settings = Settings.from_env({
        "INTERACT_DEFAULT_DEADLINE_MS": "50", "INTERACT_ROBOT_BASE_POSE": "1,2,3,0,0,0,1",
        "INTERACT_MAX_INFLIGHT": "none", "INTERACT_INLINE_WHEN_ALONE": "off", "INTERACT_TLS_CLIENT_CA": "",
        "INTERACT_MODEL_STORE": "~/models",
    })
    assert settings.default_deadline_ms == 50.0 and settings.robot_base_pose == (1, 2, 3, 0, 0, 0, 1)
    assert settings.max_inflight is None and settings.inline_when_alone is False and settings.tls_client_ca is None
    assert settings.model_store == Path("~/models").expanduser()
    with pytest.raises(ValueError, match="INTERACT_MAX_QUEUE"):
        Settings.from_env({"INTERACT_MAX_QUEUE": "many"})
    with pytest.raises(ValueError, match="INTERACT_ACCESS_LOG"):
        Settings.from_env({"INTERACT_ACCESS_LOG": "maybe"})
