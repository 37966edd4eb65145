"""What the learned predictors (``dipa``, ``app_pose``, ``app_net``) are built from.

The entry-point modules one level up hold each predictor's class and options; this package
holds the parts they share or that make one of them up: agent frames, network layers,
losses, the training loop, model files, the mean-mode gain, MobileNetV3-Small, the DiPA
backbone, the appearance base and the crop encoder. Like the predictors, it imports nothing
of pedbench but :mod:`benchmark.protocol`, and this file imports none of its modules, so a
predictor pulls in only what it uses.
"""
