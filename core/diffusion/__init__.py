"""The motion prior: a small transformer denoiser over feature windows, its noise schedule,
training loop, samplers, score-distillation losses and a self-contained checkpoint format.

Architecture: ``schedule`` holds the closed-form DDPM math; ``denoiser`` the network that
predicts ε; ``train`` turns a dataset file into a checkpoint; ``checkpoint`` saves and loads
``Prior`` objects (network + EMA + normalizer + layout + style vocabulary) without pickle;
``sampling`` and ``sds`` consume an ε-function, so a recipe (CFG, masks) composed elsewhere
drives both the samplers and the SMP reward.
"""
