"""The Home Assistant discovery document against HA's MQTT discovery rules (device-based
discovery: a device block, an origin, per component a platform, a unique id and the keys
the platform requires), and the entities a grower looks for."""

from __future__ import annotations

import asyncio

from edge.app.config import MqttConfig
from edge.app.mqtt import MqttBridge
from edge.garden.types import plant_catalog

# HA's abbreviations of the keys used (homeassistant/components/mqtt/abbreviations.py)
ABBREVIATIONS = {
    "p": "platform", "name": "name", "uniq_id": "unique_id", "stat_t": "state_topic",
    "val_tpl": "value_template", "cmd_t": "command_topic", "pl_prs": "payload_press",
    "unit_of_meas": "unit_of_measurement", "dev_cla": "device_class",
    "stat_cla": "state_class", "json_attr_t": "json_attributes_topic",
    "json_attr_tpl": "json_attributes_template", "image_topic": "image_topic",
    "content_type": "content_type",
}
REQUIRED = {"sensor": {"state_topic"}, "binary_sensor": {"state_topic"},
            "button": {"command_topic"}, "image": {"image_topic"}}
OPTIONAL = {
    "sensor": {"value_template", "unit_of_measurement", "device_class", "state_class",
               "json_attributes_topic", "json_attributes_template"},
    "binary_sensor": {"value_template", "device_class", "json_attributes_topic",
                      "json_attributes_template"},
    "button": {"payload_press"},
    "image": {"content_type"},
}
DEVICE_CLASSES = {"sensor": {"timestamp"}, "binary_sensor": {"safety", "problem"}}


def discovery() -> tuple[str, dict, MqttBridge]:
    loop = asyncio.new_event_loop()
    try:
        bridge = MqttBridge(MqttConfig(), "bed-1", loop, lambda *a: None)
        topic, doc = bridge.discovery()
    finally:
        loop.close()
    return topic, doc, bridge


def test_every_component_meets_the_discovery_schema():
    topic, doc, bridge = discovery()
    assert topic == "homeassistant/device/polyprune_bed_1/config"
    assert doc["dev"]["ids"] and doc["dev"]["name"] and doc["o"]["name"] == "polyprune"
    assert doc["avty_t"] == bridge.availability_topic
    ids = [c["uniq_id"] for c in doc["cmps"].values()]
    assert len(ids) == len(set(ids))
    for key, comp in doc["cmps"].items():
        platform = comp["p"]
        assert platform in REQUIRED, key
        full = {ABBREVIATIONS[k] for k in comp}  # KeyError: a key HA does not know
        assert REQUIRED[platform] <= full, key
        assert full - {"platform", "name", "unique_id"} <= REQUIRED[platform] | \
            OPTIONAL[platform], key
        if "dev_cla" in comp:
            assert comp["dev_cla"] in DEVICE_CLASSES[platform], key
        topics = {comp.get(k) for k in ("stat_t", "json_attr_t", "image_topic")} - {None}
        assert topics <= {bridge.state_topic, bridge.image_topic}, key
        if platform == "button":
            assert comp["cmd_t"].startswith(f"{bridge.base}/cmd/"), key


def test_the_entities_a_grower_looks_for():
    _, doc, bridge = discovery()
    cmps = doc["cmps"]
    for key in ("coverage", "diversity", "e_stopped", "not_commissioned", "operator_needed",
                "last_prune", "last_dose", "overhead", "cmd_correct_skip",
                "cmd_correct_planned"):
        assert key in cmps, key
    assert {f"share_{t}" for t in plant_catalog().names} <= set(cmps)
    assert cmps["overhead"]["image_topic"] == bridge.image_topic
    assert cmps["cmd_correct_skip"]["pl_prs"] == '{"skip": true}'
    assert cmps["e_stopped"]["p"] == "binary_sensor"
    # a button that starts a whole session asks for a confirmation: Confirm starts it
    assert cmps["cmd_prune"]["pl_prs"] == cmps["cmd_irrigate"]["pl_prs"] == '{"confirm": true}'
    assert cmps["cmd_confirm"]["cmd_t"] == f"{bridge.base}/cmd/confirm"
    assert cmps["awaiting_confirmation"]["p"] == "binary_sensor"


def test_the_overhead_image_fits_the_shipped_brokers_packets():
    import numpy as np

    from drivers.sim import GardenAppearance, render_overhead
    from edge.app.sensing import OVERLAY_MAX_BYTES, overlay_jpeg
    from edge.garden.sim import GardenSimulator
    from edge.garden.state import load_placement
    from edge.garden.types import load_parameter_set

    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 1)
    sim.run(45)
    frame = render_overhead(sim.state(), GardenAppearance(1), px_per_cm=11.6)
    jpeg = overlay_jpeg(frame.image_bgr, sim.state())
    assert jpeg is not None and jpeg[:2] == b"\xff\xd8" and len(jpeg) <= OVERLAY_MAX_BYTES
    noise = np.random.default_rng(0).integers(0, 255, (2000, 2000, 3), dtype=np.uint8)
    small = overlay_jpeg(noise, sim.state())  # the hardest image to compress: smaller steps
    assert small is None or len(small) <= OVERLAY_MAX_BYTES
