"""Training (``sempose train``): config (:mod:`~sempose.train.config`), the loop
(:mod:`~sempose.train.trainer`), its figure (:mod:`~sempose.train.plots`) and the assembly of the
SEMPose run from a config (:mod:`~sempose.train.run`). Checkpoints are :mod:`sempose.checkpoint`
(below training and inference); devices, AMP and DDP are :mod:`sempose.device`."""
