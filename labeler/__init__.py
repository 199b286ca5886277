"""The AutoSpatial rule-based labeler: tracks -> structured spatial language -> VQA datasets.

Pure numpy (+ OpenCV for images); it never imports the simulator, the policies or eval.

- ``labeler.model``: the input model every source adapts to (Frame, Pedestrian, Camera);
- ``labeler.config.LabelerConfig``: every threshold; ``labeler.vocab``: codes and phrases;
- ``labeler.labelling.label_sequence``: grounding, prediction, interaction, marking;
- ``labeler.marking``: which pedestrians get which colour box (shared with the VLM policy);
- ``labeler.vqa`` / ``labeler.dataset`` / ``labeler.pipeline``: text, records, dataset folders;
- ``labeler.sources``: CODa and ETH/UCY adapters; ``labeler.tools``: balance, split, stats.
"""
