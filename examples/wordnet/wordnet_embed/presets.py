"""The training budgets: run.py's presets, the released mammal recipe they shorten, the tuned Euclidean rate."""

from __future__ import annotations

from wordnet_embed.train import TrainConfig

__all__ = ["PRESETS", "RELEASED_MAMMALS", "TUNED_EUCLIDEAN_LR", "TUNING_GRID"]

#: run.py's budgets. Mammals: the released recipe (``RELEASED_MAMMALS``) takes 300 epochs of batches of 10 pairs
#: at lr 0.3 (0.03 per pair); on 2 shared cores we take 50 epochs of batches of 50 at lr 15 (0.3 per pair), ten
#: times the step for a sixth of the epochs (``recipe_check.py`` measures what that costs). Nouns: the same step
#: per pair (150 / 500) and a hub of the same weight (entity.n.01 is a hypernym in 11 % of the noun pairs,
#: mammal.n.01 in 18 % of the mammal pairs).
PRESETS = {
    "mammals": TrainConfig(epochs=50, batch=50, negatives=50, lr=15.0, burnin=10),
    "nouns": TrainConfig(epochs=50, batch=500, negatives=50, lr=150.0, burnin=2),
}
#: The tuned Euclidean row's learning rate, chosen by ``tune-euclidean`` (mammals, d = 5, seed 0; see README).
TUNED_EUCLIDEAN_LR = 15.0
TUNING_GRID = (1.0, 5.0, 15.0, 50.0)
#: ``train-mammals.sh`` of Nickel and Kiela's released code: lr 0.3, 300 epochs, 50 negatives, 20 burn-in epochs at
#: a tenth of the rate (the code's burn-in multiplier), batches of 10 pairs.
RELEASED_MAMMALS = TrainConfig(epochs=300, batch=10, negatives=50, lr=0.3, burnin=20, burnin_lr_factor=0.1)
