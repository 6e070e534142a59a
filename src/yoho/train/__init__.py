"""Training of the YOHO networks (needs the ``train`` extra: torch, pillow)."""

# The descriptor loss l1 of the first two stages (TrainConfig.descriptor_loss): "paper", the
# formula of the paper's equation (yoho.train.trainer.batch_hard_loss); "triplet", what the
# authors' code trains (YOHO, train/loss_val.py: yoho.train.trainer.triplet_loss). Here, not in
# the trainer, so that the command line can name them without loading torch.
DESCRIPTOR_LOSSES = ("paper", "triplet")
