from types import SimpleNamespace

import pytest
import torch

from callbacks import FiniteCheck


def test_finite_check_stops_on_a_nan_loss():
    cb = FiniteCheck()
    trainer = SimpleNamespace(current_epoch=2, global_step=17)
    cb.on_train_batch_end(trainer, None, {"loss": torch.tensor(0.5)}, None, 0)  # finite: fine
    with pytest.raises(FloatingPointError, match="non-finite training loss nan at epoch 2, step 17"):
        cb.on_train_batch_end(trainer, None, {"loss": torch.tensor(float("nan"))}, None, 3)


def test_finite_check_refuses_a_checkpoint_with_nan_weights():
    cb = FiniteCheck()
    module = torch.nn.Linear(2, 2)
    cb.on_save_checkpoint(None, module, {})
    with torch.no_grad():
        module.weight[0, 0] = float("inf")
    with pytest.raises(FloatingPointError, match="parameter weight is non-finite"):
        cb.on_save_checkpoint(None, module, {})
