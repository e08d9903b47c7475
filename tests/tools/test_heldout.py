"""The held-out gardens of the perception figures, and the training tools' guard."""

from __future__ import annotations

import pytest

from tools.heldout import HELD_OUT_SEEDS, HeldOutSeedError, held_out_gardens, refuse_held_out
from tools.pp.data import garden_seeds as prunepoint_garden_seeds
from tools.seg.data import garden_seeds as segmentation_garden_seeds


def test_ten_fixed_gardens_of_the_protocol():
    gardens = held_out_gardens()
    assert len(gardens) >= 10 and [g.seed for g in gardens] == list(HELD_OUT_SEEDS)
    again = held_out_gardens()
    for g, h in zip(gardens, again, strict=True):
        assert g.placement == h.placement  # the same gardens every time
        assert len(g.placement.plants) == 20 and len(g.placement.type_names) == 10
    layouts = {tuple(p.seed_cm for p in g.placement.plants) for g in gardens}
    assert len(layouts) == len(gardens)
    assert [g.seed for g in held_out_gardens(3)] == list(HELD_OUT_SEEDS[:3])
    with pytest.raises(ValueError, match="there are 10 held-out gardens"):
        held_out_gardens(11)


def test_the_training_tools_default_gardens_are_not_held_out():
    assert refuse_held_out("seg", segmentation_garden_seeds(10, 0)) == list(range(10))
    assert refuse_held_out("pp", prunepoint_garden_seeds(4, 1)) == [100, 101, 102, 103]


@pytest.mark.parametrize(("tool", "seeds"), [
    ("train_segmentation", segmentation_garden_seeds(3, 7700)),     # 7_700_000 + c
    ("train_prunepoints", prunepoint_garden_seeds(4, 77000)),      # 7_700_000 + c
])
def test_a_training_run_that_would_render_a_held_out_garden_is_refused(tool, seeds):
    with pytest.raises(HeldOutSeedError, match=rf"{tool}: garden seeds \[7700001, 7700002"):
        refuse_held_out(tool, seeds)


def test_the_seeds_trained_on_come_from_the_samples_themselves():
    import numpy as np

    from tools.heldout import held_out_gardens
    from tools.seg.data import Sample, render_cycle, sample_garden_seeds

    g = held_out_gardens(1)[0]
    rendered = list(render_cycle(g.placement, g.seed, [3], 1.0))
    assert sample_garden_seeds(rendered) == [g.seed]
    with pytest.raises(HeldOutSeedError, match="7700001"):  # e.g. from a cached data file
        refuse_held_out("train_segmentation", sample_garden_seeds(rendered))
    blank = np.zeros((2, 2, 3), np.uint8)
    with pytest.raises(ValueError, match="does not name its seed"):
        sample_garden_seeds([Sample(blank, blank[..., 0], 1, "somewhere")])


@pytest.mark.parametrize("card", ["segmentation", "segmentation_int8", "prunepoints"])
def test_the_shipped_models_name_their_training_gardens_and_none_is_held_out(card):
    import json

    from edge.perception.model_card import MODELS_DIR

    training = json.loads((MODELS_DIR / f"{card}.json").read_text())["training"]
    seeds = [*training.get("lineage_garden_seeds", []), *training["garden_seeds"]]
    assert seeds and all(isinstance(s, int) for s in seeds)
    assert refuse_held_out(card, seeds) == sorted(set(seeds))


def test_the_twin_services_looks_are_refused_for_training():
    from drivers.sim import twin_looks_seed
    from tools.heldout import is_reserved

    demo_looks = twin_looks_seed(1)  # the demo's default cycle
    assert demo_looks == 7_800_001 and is_reserved(demo_looks) and not is_reserved(1)
    with pytest.raises(HeldOutSeedError, match="looks of the twin service's and the demo's"):
        refuse_held_out("train_segmentation", segmentation_garden_seeds(2, 7800))
    with pytest.raises(ValueError, match=r"cycle must lie in 1\.\.10000"):
        twin_looks_seed(0)



def test_lone_plant_looks_are_drawn_again_when_reserved():
    import numpy as np

    from tools.pp.data import lone_plant_looks_seed

    class Draws:  # a generator whose first draws fall on reserved seeds
        def __init__(self, values: list[int]) -> None:
            self.values = values

        def integers(self, high: int) -> int:
            return self.values.pop(0)

    reserved = [7_800_001, HELD_OUT_SEEDS[0], 12345]
    assert lone_plant_looks_seed(Draws(reserved)) == 12345  # type: ignore[arg-type]
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert lone_plant_looks_seed(a) == int(b.integers(1 << 30))  # ordinary draws unchanged
