"""Helpers of the policy tests (a uniquely named module: `conftest` names collide across folders)."""

from radar_mjx.policy import train


def tiny_train_config(ckpt_dir, bank_path, **kw):
    """A TrainConfig of the trainer tests' shapes (one compile of the jitted chunk per session);
    `kw` overrides any field."""
    base = dict(ckpt_dir=str(ckpt_dir), model="tiny", compute_dtype="float32", mesh_bank=bank_path,
                tasks_per_step=1, samples_per_task=2, t_max=256, pretrain_steps=0, pretrain_batch=2,
                pretrain_queries=32, steps_per_call=25, eval_tasks=0, moments_dtype="float32",
                time_budget_s=3600.0, ckpt_every_s=1e9, grip_hold_steps=4)
    return train.TrainConfig(**(base | kw))
