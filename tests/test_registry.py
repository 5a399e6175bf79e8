"""The backbone and task registries: names, aliases, errors, duplicates, entry points."""

from __future__ import annotations

import pytest

from lemurs.backbones import BACKBONES, Backbone, create_backbone, list_backbones, register_backbone
from lemurs.registry import Registry, UnknownNameError
from lemurs.tasks import create_task, list_tasks


def test_names_are_case_and_separator_insensitive():
    assert "self_attention" in list_backbones()
    for name in ("self_attention", "Self-Attention", "SELF_ATTENTION", "lemurs", "LEMURS"):
        backbone = create_backbone(name, in_features=4, out_features=16)
        assert type(backbone).__name__ == "SelfAttention"
    assert list_tasks() == sorted(list_tasks())
    assert create_task("Time-Varying-Swapping").name == "time_varying_swapping"


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(UnknownNameError) as error:
        create_backbone("transformer-xl", in_features=4, out_features=16)
    message = str(error.value)
    assert "unknown backbone 'transformer-xl'" in message
    for name in list_backbones():
        assert name in message
    with pytest.raises(UnknownNameError, match="valid tasks: " + ", ".join(list_tasks())):
        create_task("swapping")


def test_duplicate_registration_is_an_error():
    with pytest.raises(ValueError, match="already registered"):
        register_backbone("self_attention")(Backbone)
    with pytest.raises(ValueError, match="already registered"):
        register_backbone("Self-Attention")(Backbone)
    with pytest.raises(ValueError, match="already registered"):
        register_backbone("brand_new", aliases=("lemurs",))(Backbone)
    assert "brand_new" not in BACKBONES


def test_register_and_unregister():
    registry: Registry = Registry("widget")

    @registry.register("round-widget", aliases=("disc",))
    def make(size: int = 1):
        return ("round", size)

    assert registry.names() == ["round_widget"]
    assert registry.create("Disc", size=3) == ("round", 3)
    registry.unregister("disc")
    assert len(registry) == 0 and "round_widget" not in registry


def test_entry_point_plugins_are_loaded(monkeypatch):
    import lemurs.registry as registry_module

    class FakeEntryPoint:
        name = "plugin-widget"
        value = "somewhere:PluginWidget"

        def load(self):
            return lambda: "plugged in"

    def fake_entry_points(group):
        assert group == "test.widgets"
        return [FakeEntryPoint()]

    monkeypatch.setattr(registry_module, "entry_points", fake_entry_points)
    registry: Registry = Registry("widget", entry_point_group="test.widgets")
    assert registry.names() == ["plugin_widget"]
    assert registry.create("plugin_widget") == "plugged in"


def test_broken_plugin_error_names_it(monkeypatch):
    import lemurs.registry as registry_module

    class BrokenEntryPoint:
        name = "broken"
        value = "missing.module:Thing"

        def load(self):
            raise ModuleNotFoundError("No module named 'missing'")

    monkeypatch.setattr(registry_module, "entry_points", lambda group: [BrokenEntryPoint()])
    registry: Registry = Registry("widget", entry_point_group="test.widgets")
    with pytest.raises(ImportError, match="plugin 'broken' .*missing.module:Thing"):
        registry.names()
