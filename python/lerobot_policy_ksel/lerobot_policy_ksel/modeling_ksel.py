"""`KselPolicy`: a LeRobot ACT whose chunks a ksel rule executes.

`select_action` runs the firmware's chunk executor (`ksel.Executor`) and
calls ACT only when the executor asks for a chunk. The selector's features
are ACT's encoder output as host-harness reads it for an imported policy:
`[mean of the image tokens, the joint-state token, the latent token]`
(3 x d_model), from the encoder's memory with the latent at zero.
"""

import atexit
import json

import numpy as np
import torch
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.pretrained import PreTrainedPolicy

import ksel

from .configuration_ksel import KselConfig
from .processor_ksel import RAW_STATE, act_processors
from .rules import ChunkRule, make_executor

#: Encoder tokens before the image tokens: the latent, then the joint state.
FIRST_IMAGE_TOKEN = 2


def check_image(image: "ksel.Image", act_config) -> None:
    """Refuses a selector image trained for another ACT's shape."""
    features = 3 * act_config.dim_model
    if image.encoder_dim != features:
        raise ValueError(
            f"the selector image reads {image.encoder_dim} encoder features; this ACT gives "
            f"{features} (3 x dim_model {act_config.dim_model}): train one for it with "
            "host-harness train-selector"
        )
    if image.chunk_len != act_config.chunk_size:
        raise ValueError(
            f"the selector image was trained on chunks of {image.chunk_len} actions; "
            f"this ACT's are {act_config.chunk_size}"
        )


class KselPolicy(PreTrainedPolicy):
    """A LeRobot ACT with a ksel chunk rule (see `KselConfig`)."""

    config_class = KselConfig
    name = "ksel"

    def __init__(self, config: KselConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.act = ACTPolicy.from_pretrained(config.act_path)
        self.act.eval()
        if config.rule == "selector":
            check_image(ksel.Image.load(config.image), self.act.config)
        # Un-normalises each chunk: the ACT's own postprocessor.
        _, self._unnormalize = act_processors(config.act_path)
        self._memory = None
        self.act.model.encoder.register_forward_hook(self._keep_memory)
        self._episode = 0
        self._rule = None
        # The last episode's decisions, when the process ends.
        atexit.register(self._log)

    def _keep_memory(self, module, inputs, output):
        self._memory = output  # (S, B, d): latent, state, image tokens

    def get_optim_params(self) -> dict:
        return {}

    def forward(self, batch):
        raise NotImplementedError("ksel policies run inference only; train the ACT with LeRobot")

    def reset(self):
        """A new episode: logs the last one's decisions and starts afresh."""
        self._log()
        self._rule = ChunkRule(
            make_executor(
                self.config.rule,
                image=self.config.image,
                k=self.config.k,
                threshold=self.config.threshold,
            ),
            measured=self.config.rule == "trigger",
        )

    @torch.no_grad()
    def predict_action_chunk(self, batch) -> torch.Tensor:
        """ACT's chunk (normalised, (B, K, 14)); keeps its encoder memory."""
        return self.act.predict_action_chunk(batch)

    @torch.no_grad()
    def select_action(self, batch) -> torch.Tensor:
        state = batch[RAW_STATE] if RAW_STATE in batch else None
        if state is not None and state.shape[0] != 1:
            raise ValueError("the ksel policy runs one environment at a time: --eval.batch_size=1")
        if self._rule is None:
            self.reset()

        def query():
            chunk = self.predict_action_chunk(batch)[0]  # (K, 14), normalised
            actions = self._unnormalize(chunk).to(torch.float32).cpu().numpy()
            memory = self._memory[:, 0]  # (S, d)
            features = torch.cat(
                [memory[FIRST_IMAGE_TOKEN:].mean(dim=0), memory[1], memory[0]]
            )  # (3d,)
            return np.ascontiguousarray(actions), features.to(torch.float32).cpu().numpy()

        joints = None if state is None else state[0].to(torch.float32).cpu().numpy()
        target = self._rule.next_target(query, joints)
        return torch.from_numpy(target.copy()).unsqueeze(0)  # (1, 14), joint units

    def _log(self):
        if self._rule is not None and self._rule.ks and self.config.decisions_log:
            with open(self.config.decisions_log, "a") as f:
                f.write(json.dumps({"episode": self._episode, "ks": self._rule.ks}) + "\n")
            self._episode += 1
