"""Checkpoints that keep every model but only the newest replay buffer."""

from __future__ import annotations

from pathlib import Path

from stable_baselines3.common.callbacks import CheckpointCallback


class LatestBufferCheckpoint(CheckpointCallback):
    """SB3's ``CheckpointCallback``, deleting older replay buffers once a new one is written.

    A predator-prey buffer is ~200 MB against a 2 MB model: one per 10k steps filled the disk over
    a grid of runs, and only the newest is needed to resume. Older buffers go only after the new
    one is written in full, so a run stopped mid-save still resumes from the checkpoint before.
    """

    def _on_step(self) -> bool:
        saving = self.n_calls % self.save_freq == 0
        result = super()._on_step()
        newest = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
        if saving and newest.exists():
            for older in newest.parent.glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                if older != newest:
                    older.unlink()
        return result


class RolloutCheckpoint(CheckpointCallback):
    """SB3's ``CheckpointCallback`` for an on-policy algorithm (FCMNet): it saves the model when the
    first rollout after every ``save_freq`` steps starts, that is between an update and the next
    collection, so a run resumed from it loses no collected step. SB3's callback saves mid-rollout:
    the steps of the half-collected rollout count in the saved step counter but were never trained
    on, and a run resumed from there trains on fewer steps than one that was never stopped.
    """

    def _init_callback(self) -> None:
        super()._init_callback()
        self._due = False

    def _on_step(self) -> bool:
        self._due = self._due or self.n_calls % self.save_freq == 0
        return True

    def _on_rollout_start(self) -> None:
        if self._due:
            self._due = False
            self.num_timesteps = self.model.num_timesteps  # the path names the step of the save
            self.model.save(self._checkpoint_path(extension="zip"))
