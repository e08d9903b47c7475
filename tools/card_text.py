"""What every model card says about use, limits and data, beside the figures of its run."""

from __future__ import annotations

TWIN_ONLY = ("every training and test image is a render of the digital twin (drivers/sim:"
             " procedural leaves, soil, light and shadows), none a photograph")

SEGMENTATION = {
    "intended_use": "label each pixel of the garden's overhead image (a FarmBot bed seen"
                    " from above, 1.5 x 1.5 m halves, at the card's camera scale) with one of"
                    " the ten plant types of the seed paper or soil, for bounding-disk"
                    " tracking, coverage and diversity; with the location prior of the"
                    " tracked state (edge/perception/prior.py)",
    "limitations": [
        TWIN_ONLY + ": how it does on real photos is unmeasured",
        "only the ten types of the catalog; any other plant, weed or object is labelled as"
        " one of them or as soil",
        "the small, low types (sorrel, red lettuce, cilantro) are the weakest, and a type"
        " under a taller plant's leaves is not seen (the camera sees the top leaf only)",
        "scored on the ten held-out twin gardens of tools/heldout.py (see metrics)",
    ],
    "real_photos": "photograph the bed with the overhead camera, label the photos with this"
                   " model (polyprune segment), correct the masks with"
                   " tools/aggregate_labels.py, list the pairs in a manifest and make"
                   " training tiles with tools/photo_dataset.py, then fine-tune this model with"
                   " tools/train_segmentation.py --init-from models/segmentation.onnx"
                   " --extra-data; keep some gardens' photos out"
                   " of training to score the model on them",
}

PRUNEPOINTS = {
    "intended_use": "find the leaf centres of one plant in a crop of the overhead image"
                    " around its tracked disk, as candidate prune points for"
                    " edge/perception/prunepoints.py (selection keeps points on the plant's"
                    " mask and away from the disk's edge)",
    "limitations": [
        TWIN_ONLY + ": how it does on real photos is unmeasured",
        "trained on lone plants of six types and on plants in rendered gardens, both with"
        " the twin's leaf centres (labels a real garden's photos lack: see real_photos), the"
        " gardens aligned with the lone plants by the domain classifier",
        "its points lie farther from the plant centre than the baseline's, as the true leaf"
        " centres do (see metrics: the baseline's points are halfway to the mask's edge in"
        " eight sectors, so their centroid sits near the centre whatever the leaves)",
    ],
    "real_photos": "label leaf centres on crops of real overhead photos (one point per leaf"
                   " blade, as drivers/sim's leaf truth) and add them to the source set of"
                   " tools/train_prunepoints.py, or use the photos unlabelled as its target"
                   " domain; score on crops of gardens kept out of training",
}
