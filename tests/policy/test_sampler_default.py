"""Issue 22 finding 4: the executor, the closed-loop evaluation and the trainer's evaluation use
the sampler the held-out probe favours (x0 jumps at the trailing timesteps), not DDIM leading,
whose first step claims k = 75 for an input of pure noise."""

from radar_mjx.policy import diffusion, executor, train_steps


def test_default_sampler_starts_at_the_noise_level_of_its_input(tiny_params, tiny_cfg):
    pol = executor.GNNPolicy(params=tiny_params, cfg=tiny_cfg)
    assert (pol.mode, pol.spacing) == diffusion.SAMPLERS[diffusion.DEFAULT_SAMPLER] == ("x0", "trailing")
    ts = diffusion.ddim_timesteps(pol.num_steps, tiny_cfg.diffusion_steps, pol.spacing)
    assert list(ts) == [99, 74, 49, 24]
    assert diffusion.ddim_timesteps(4, 100, "leading")[0] == 75


def test_trainer_evaluates_the_default_sampler_first():
    assert train_steps.EVAL_SAMPLERS[0] == diffusion.DEFAULT_SAMPLER
    assert set(train_steps.EVAL_SAMPLERS) == set(diffusion.SAMPLERS)
