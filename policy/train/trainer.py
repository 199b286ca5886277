"""Supervised fine-tuning of an image-text-to-text model on a dataset folder's ``llava.json``
(the options and their defaults: policy/train/recipes.py; the records used and their collation:
policy/train/data.py).

- The loop is the Hugging Face ``Trainer``: checkpoints every ``save_every`` optimizer steps in
  ``OUT/checkpoints/checkpoint-N``, ``resume`` continues from the latest one (same options
  required), gradient accumulation, bf16 autocast for real checkpoints on CUDA, and data-parallel
  training under ``accelerate launch``. The project keeps its own parts: the data order
  (``epoch_order``), the assistant-only labels (the collator), the optimizer groups, the loss
  log and the progress bar. Seeded: same options, same model, bit for bit on one kernel path
  (``kernel_path``). An epoch is ``steps_per_epoch`` optimizer steps, as the Trainer counts
  them: with ``grad_accum`` > 1 an epoch's last step may accumulate fewer micro-batches.
"""
from __future__ import annotations

import json
import math
import os
import random
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from autospatial_common.files import atomic_write_text, follow_umask, json_safe
from autospatial_common.run_record import (
    INSTEAD_OF_RESUME,
    RUN_FILE,
    RunRecord,
    check_resume,
    discard_output,
    read_record,
)
from policy.train.data import build_samples, corpus_texts, data_parts, first_image_size, select_records, trained_on
from policy.train.recipes import RUN_ONLY, TINY, TrainOptions, opts_fingerprint

# --- model --------------------------------------------------------------------------------

def pick_device(requested: str | None = None) -> str:
    import torch

    if requested:
        return requested
    return "cuda" if torch.cuda.is_available() else "cpu"


def kernel_path(device: str) -> str:
    """The arithmetic a model is trained with: torch's version and its CPU instruction set (or the
    GPU). Training is deterministic on one kernel path only. On another one (AVX-512 instead of
    AVX2, say) the same data and seed give other weights: the roundings differ, and over hundreds
    of steps those differences grow. The closed-loop results of the tiny model then differ about
    as much as between two seeds (docs/RESULTS.md)."""
    import torch

    if device.startswith("cuda"):   # "cuda" or "cuda:N" (--device)
        return f"torch {torch.__version__}, CUDA on {torch.cuda.get_device_name(torch.device(device))}"
    if device.startswith("mps"):
        return f"torch {torch.__version__}, MPS"
    return f"torch {torch.__version__}, CPU {torch.backends.cpu.get_cpu_capability()}"


def prepare_base(options: TrainOptions, llava: list[dict[str, Any]]) -> Path:
    """The folder the run starts from: a real checkpoint, or a tiny model built in OUT/untrained."""
    if options.model != TINY:
        base = Path(options.model)
        if not (base / "config.json").is_file():
            raise FileNotFoundError(f"--model {base}: not a model folder (no config.json); "
                                    "use 'tiny' or a local checkpoint")
        return base
    from policy.models.tiny import TinyConfig, build_tiny_model

    target = Path(options.out) / "untrained"
    if options.resume and (target / "config.json").is_file():
        return target
    values = {**options.tiny_config, "seed": options.seed}
    images = [Path(options.data) / item["image"] for item in llava if item.get("image")]
    if images and "image_mean" not in values:
        from policy.models.images import image_statistics

        values["image_mean"], values["image_std"] = image_statistics(images)
    return build_tiny_model(target, texts=corpus_texts(llava), config=TinyConfig(**values))


def load_for_training(base: Path, options: TrainOptions, device: str):
    import torch
    from transformers import AutoModelForImageTextToText, AutoProcessor

    dtype = torch.bfloat16 if device.startswith("cuda") and options.model != TINY else torch.float32
    processor = AutoProcessor.from_pretrained(base)
    model = AutoModelForImageTextToText.from_pretrained(base, dtype=dtype)
    if options.lora:
        from policy.models.families import with_lora

        if options.model != TINY:
            # Activations recomputed in the backward pass instead of kept (transformers' current
            # API; it also makes the embeddings' output require grad, which the frozen layers need).
            model.activation_checkpointing_enable()
        # Adapters where this architecture keeps its language model (policy/models/families.py).
        model = with_lora(model, options.lora_r, options.lora_alpha, options.lora_dropout)
    return processor, model   # the Trainer places it (on each process's device under accelerate launch)


def _param_groups(model, opts: TrainOptions) -> list[dict[str, Any]]:
    vision, rest = [], []
    for name, param in model.named_parameters():
        if param.requires_grad:
            (vision if ".vision_tower." in f".{name}" else rest).append(param)
    groups = [{"params": rest, "lr": opts.lr}]
    if vision:
        groups.append({"params": vision, "lr": opts.lr * opts.vision_lr_scale})
    return groups


# --- checkpoints ---------------------------------------------------------------------------

# The Trainer writes OUT/checkpoints/checkpoint-N (weights, optimizer, scheduler, RNG states,
# trainer_state.json); this file, written once the Trainer has finished the folder, adds what the
# Trainer does not know (the options, the running loss, the skipped records). A folder without it
# was cut off mid-write and is never resumed from: a checkpoint is complete or absent.
RUN_STATE = "autospatial_run.json"


def _checkpoints(out: Path) -> list[Path]:
    root = out / "checkpoints"
    if not root.is_dir():
        return []
    done = [p for p in root.glob("checkpoint-*") if p.name.split("-")[1].isdigit() and (p / RUN_STATE).is_file()]
    return sorted(done, key=lambda p: int(p.name.split("-")[1]))


# --- the loop (the Hugging Face Trainer) ---------------------------------------------------

def steps_per_epoch(n_samples: int, batch_size: int, grad_accum: int, processes: int = 1) -> int:
    """Optimizer steps in one pass, counted as the Trainer counts them: each process takes whole
    micro-batches in turn (accelerate's sharding), and an epoch's last accumulation may be short."""
    micro = math.ceil(math.ceil(n_samples / batch_size) / processes)
    return max(1, math.ceil(micro / grad_accum))


def answer_token_weights(processor, vocab: int, grounding: float, action: float = 1.0):
    """A (vocab,) tensor: ``grounding`` for each token that is one whole grounding phrase,
    ``action`` for each that is one whole action phrase, 1 elsewhere (a tokenizer that splits a
    phrase into several tokens leaves them at 1)."""
    import torch

    from policy.actions import ALL_ACTIONS
    from policy.models.prompts import grounding_phrases

    tokenizer = getattr(processor, "tokenizer", processor)
    weights = torch.ones(vocab)
    for phrases, weight in ((grounding_phrases(), grounding), ([a.phrase() for a in ALL_ACTIONS], action)):
        for phrase in phrases:
            for text in (" " + phrase, phrase):
                ids = tokenizer(text, add_special_tokens=False)["input_ids"]
                if len(ids) == 1 and ids[0] < vocab:
                    weights[ids[0]] = weight
    return weights


def answer_loss(model, inputs, return_outputs: bool = False, token_weights=None):
    """The causal LM loss over the label tokens (the mean, as Hugging Face computes it; with
    ``token_weights``, a (vocab,) tensor from answer_token_weights, the mean weighted by
    ``token_weights[each target id]``), from the logits of the answer positions only: the
    prompt and image tokens are three quarters of a sequence, and their (tokens x vocabulary)
    logits, never part of the loss, would cost the tiny model compute and a real checkpoint most
    of a step's memory."""
    import torch

    from policy.models.batching import IGNORE_INDEX

    labels = inputs["labels"]
    keep = torch.zeros_like(labels, dtype=torch.bool)
    keep[:, :-1] = labels[:, 1:].ne(IGNORE_INDEX)   # the position before each label token predicts it
    outputs = model(**{k: v for k, v in inputs.items() if k != "labels"}, logits_to_keep=keep)
    target = labels[:, 1:][keep[:, :-1]]
    if token_weights is None:
        loss = torch.nn.functional.cross_entropy(outputs.logits.float(), target)
    else:
        losses = torch.nn.functional.cross_entropy(outputs.logits.float(), target, reduction="none")
        weights = token_weights[target]
        loss = (losses * weights).sum() / weights.sum()
    return (loss, outputs) if return_outputs else loss


def _trainer_parts(sampler: type):
    """The Trainer subclass, drawing its data order from ``sampler`` (data_parts' EpochOrder), and
    its callback (defined here: transformers loads lazily)."""
    import torch
    from transformers import Trainer, TrainerCallback

    from policy.models.batching import IGNORE_INDEX

    class SFTTrainer(Trainer):
        """The Trainer with the project's optimizer groups and per-micro-batch loss mean."""

        def __init__(self, *args, opts: TrainOptions, **kwargs):
            super().__init__(*args, **kwargs)
            self.opts = opts
            # The loss of a micro-batch is its mean over its label tokens, divided by the
            # accumulation steps (not token-weighted across the accumulated micro-batches), so
            # that the same options keep giving the same model.
            self.model_accepts_loss_kwargs = False
            self.micro, self.running, self.first_loss = 0, None, None
            self.token_weights = None   # grounding_/action_weight's per-token weights, made on the first step

        def _get_train_sampler(self, train_dataset=None):
            return sampler(len(train_dataset if train_dataset is not None else self.train_dataset), self.opts.seed)

        def create_optimizer(self, model=None):
            if self.optimizer is None:
                # the vision tower learns at lr * vision_lr_scale
                self.optimizer = torch.optim.AdamW(_param_groups(model if model is not None else self.model, self.opts),
                                                   lr=self.opts.lr, weight_decay=self.opts.weight_decay)
            return self.optimizer

        def _load_from_checkpoint(self, resume_from_checkpoint, model=None):
            model = model if model is not None else self.model
            if hasattr(model, "peft_config"):   # adapters (and the projector): peft reads its own files
                return super()._load_from_checkpoint(resume_from_checkpoint, model)
            # save_pretrained writes some families (LLaVA-OneVision) under their legacy key names and
            # only from_pretrained maps them back; the Trainer's raw load_state_dict would miss them all.
            saved = type(model).from_pretrained(resume_from_checkpoint, dtype=model.dtype)
            missing, unexpected = model.load_state_dict(saved.state_dict(), strict=False)
            if missing or unexpected:
                raise ValueError(f"{resume_from_checkpoint}: weights do not match the model "
                                 f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
            del saved

        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            self.micro += 1
            if not bool(inputs["labels"].ne(IGNORE_INDEX).any()):   # every record of it was skipped
                zero = sum(p.sum() for p in model.parameters() if p.requires_grad) * 0.0
                return (zero, None) if return_outputs else zero
            if "pixel_values" in inputs:
                inputs = {**inputs,
                          "pixel_values": inputs["pixel_values"].to(self.accelerator.unwrap_model(model).dtype)}
            weighted = self.opts.grounding_weight != 1.0 or self.opts.action_weight != 1.0
            loss = answer_loss(model, inputs, return_outputs, self._token_weights(model) if weighted else None)
            value = float((loss[0] if return_outputs else loss).detach())
            self.first_loss = value if self.first_loss is None else self.first_loss
            self.running = value if self.running is None else 0.9 * self.running + 0.1 * value
            return loss

        def _token_weights(self, model):
            if self.token_weights is None:
                vocab = self.accelerator.unwrap_model(model).get_output_embeddings().weight.shape[0]
                self.token_weights = answer_token_weights(self.data_collator.processor, vocab,
                                                          self.opts.grounding_weight,
                                                          self.opts.action_weight).to(self.accelerator.device)
            return self.token_weights

    class Progress(TrainerCallback):
        """The progress bar, train_log.jsonl, --stop-after and the run state in each checkpoint."""

        def __init__(self, trainer: SFTTrainer, collator: Any, log_path: Path, desc: str, show: bool):
            self.trainer, self.collator, self.log_path = trainer, collator, log_path
            self.desc, self.show, self.bar, self.stopped = desc, show, None, False

        def on_train_begin(self, args, state, control, **kwargs):
            if state.is_world_process_zero:
                from tqdm import tqdm

                self.bar = tqdm(total=state.max_steps, initial=state.global_step, desc=self.desc, unit="step",
                                disable=not self.show, dynamic_ncols=True)

        def on_step_end(self, args, state, control, lr_scheduler=None, **kwargs):
            t, opts = self.trainer, self.trainer.opts
            last = state.global_step >= state.max_steps
            if opts.stop_after is not None and state.global_step >= opts.stop_after and not last:
                control.should_save = control.should_training_stop = True
                self.stopped = True
            if last:
                control.should_save = False   # the finished run's result is the model, not a checkpoint
            loss = t.running
            if args.world_size > 1:   # the log gives the mean of every process's loss, not process 0's alone
                local = torch.tensor([float("nan") if loss is None else loss], device=t.accelerator.device)
                every = t.accelerator.gather(local)
                loss = None if bool(every.isnan().all()) else float(every.nanmean())
            if not state.is_world_process_zero:
                return control
            epoch = t.micro / max(1, t.steps_in_epoch)
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{loss:.3f}" if loss is not None else "-", epoch=f"{epoch:.2f}")
            row = {"step": state.global_step, "micro": t.micro, "loss": loss, "lr": lr_scheduler.get_last_lr()[0]}
            with open(self.log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(json_safe(row), allow_nan=False) + "\n")   # a NaN loss is logged as null
            return control

        def on_save(self, args, state, control, **kwargs):
            from accelerate.utils import gather_object

            t = self.trainer
            skipped = gather_object(self.collator.skipped) if args.world_size > 1 else self.collator.skipped
            if state.is_world_process_zero:
                run = {"step": state.global_step, "micro": t.micro, "running": t.running,
                       "first_loss": t.first_loss, "skipped": skipped, "options": opts_fingerprint(t.opts)}
                folder = Path(args.output_dir) / f"checkpoint-{state.global_step}"
                atomic_write_text(folder / RUN_STATE, json.dumps(json_safe(run), allow_nan=False, indent=2) + "\n")
                follow_umask(folder)    # the checkpoint's weights, 0600 from safetensors
            return control

        def on_train_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.close()

    return SFTTrainer, Progress


def train(options: TrainOptions, progress: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Run (or resume) a training run on the Hugging Face Trainer; the trained model is saved in
    ``options.out``. Returns a summary. ``overwrite``: once the options and the data are checked,
    delete what ``out`` holds of an earlier training run (its checkpoints, its model) and start
    over (one process only). Under ``accelerate launch`` every process runs this and
    the Trainer runs data-parallel (DDP); process 0 writes the logs and the model."""
    from labeler.dataset import load_dataset

    opts = options.resolved()
    out, data_dir = Path(opts.out), Path(opts.data)
    records, manifest = load_dataset(data_dir)  # bad input fails before torch loads
    if opts.resume and not _checkpoints(out):
        # starting afresh on --resume would silently redo (or overwrite) work the user meant to keep
        raise ValueError(f"--resume: {out} has no checkpoint to resume from (checkpoints/checkpoint-* missing); "
                         "run without --resume to start a new training run")
    if opts.device not in (None, "cpu", "cuda", "mps"):
        raise ValueError(f"device={opts.device!r}: must be 'cpu', 'cuda' or 'mps' (choose GPUs with "
                         "CUDA_VISIBLE_DEVICES, several with accelerate launch)")

    import torch
    from transformers import TrainingArguments

    from policy.models.prompts import system_prompt
    from policy.models.tiny import model_display_name, read_marker, write_marker

    llava, counts = select_records(records, opts)
    if not llava:
        raise ValueError(f"{data_dir}: no training records after the split and mixing options ({counts})")
    system = system_prompt() if opts.system_prompt else None
    samples = build_samples(data_dir, llava, system)
    if overwrite:
        if opts.resume:
            raise ValueError("--overwrite and --resume: choose one (--overwrite deletes what --resume keeps)")
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:   # each process would delete the others' start
            raise ValueError("--overwrite: not under accelerate launch; start over with one process, or choose "
                             "another --out")
        from policy.models.tiny import MARKER_FILE

        # checkpoints/, the model's marker: what a training run, before run.json existed, left
        discard_output(out, "train", (RUN_FILE, "checkpoints", MARKER_FILE))
    checkpoints = _checkpoints(out)
    if checkpoints and not opts.resume:
        raise FileExistsError(f"{out}: holds checkpoints of an earlier run; pass --resume to continue it, "
                              "--overwrite to start over, or choose another --out")
    run_state: dict[str, Any] = {}
    run = RunRecord("train", asdict(opts), unchecked=("out", *RUN_ONLY))
    if opts.resume:
        run_state = json.loads((checkpoints[-1] / RUN_STATE).read_text())
        # a checkpoint written before run.json existed holds the run's options itself
        check_resume(out, run, held=read_record(out) or {"options": run_state["options"]},
                     start_over=INSTEAD_OF_RESUME, resume_flag="--resume")

    random.seed(opts.seed)
    torch.manual_seed(opts.seed)
    device = pick_device(opts.device)
    # bf16 autocast for real checkpoints on a GPU that has it; the tiny model trains in fp32 everywhere
    bf16 = device == "cuda" and opts.model != TINY and torch.cuda.is_bf16_supported()
    args = TrainingArguments(
        output_dir=str(out / "checkpoints"), per_device_train_batch_size=opts.batch_size,
        gradient_accumulation_steps=opts.grad_accum, learning_rate=opts.lr, weight_decay=opts.weight_decay,
        max_grad_norm=opts.max_grad_norm, lr_scheduler_type="cosine", max_steps=1,   # set below
        save_strategy="steps", save_steps=opts.save_every, save_total_limit=opts.keep_checkpoints,
        logging_strategy="steps", logging_steps=max(1, min(50, opts.save_every)), report_to=opts.report_to,
        disable_tqdm=True, seed=opts.seed, use_cpu=device == "cpu", bf16=bf16,
        remove_unused_columns=False, dataloader_num_workers=0,   # the collator counts the skipped records
        # some parameters sit out some micro-batches (the vision tower on text-only records,
        # image_newline on single-view images), which DDP must be told
        ddp_find_unused_parameters=True)
    with args.main_process_first(local=False, desc="the tiny model's untrained start"):
        base = prepare_base(opts, llava)   # process 0 builds OUT/untrained, the others then read it
    processor, model = load_for_training(base, opts, device)
    max_length = opts.max_length or int(getattr(model.config.get_text_config(), "max_position_embeddings", 4096))
    pad_id = processor.tokenizer.pad_token_id
    if pad_id is None:
        pad_id = processor.tokenizer.eos_token_id

    processes = max(1, args.world_size)
    per_epoch = steps_per_epoch(len(samples), opts.batch_size, opts.grad_accum, processes)
    total_steps = max(1, round(opts.epochs * per_epoch))
    args.max_steps = total_steps
    args.warmup_steps = math.ceil(opts.warmup_ratio * total_steps)

    EpochOrder, Records, Collator = data_parts()
    SFTTrainer, Progress = _trainer_parts(EpochOrder)
    collator = Collator(processor, max_length, pad_id)
    collator.skipped = list(run_state.get("skipped", []))
    trainer = SFTTrainer(model=model, args=args, train_dataset=Records(samples), data_collator=collator, opts=opts)
    if trainer.is_fsdp_enabled or trainer.is_deepspeed_enabled:
        raise ValueError("train runs data-parallel (accelerate launch with DDP); FSDP and DeepSpeed are not "
                         "supported: the LoRA merge and the final save need whole parameters on process 0")
    trainer.steps_in_epoch = math.ceil(math.ceil(len(samples) / opts.batch_size) / processes)
    from transformers.trainer_callback import PrinterCallback

    trainer.remove_callback(PrinterCallback)   # train_log.jsonl and the bar report instead
    if run_state:
        trainer.micro, trainer.running, trainer.first_loss = (run_state["micro"], run_state["running"],
                                                              run_state["first_loss"])
    log_path = out / "train_log.jsonl"
    main = trainer.is_world_process_zero()
    if main:
        out.mkdir(parents=True, exist_ok=True)
        run.write(out)
        if not run_state:
            log_path.unlink(missing_ok=True)
    callback = Progress(trainer, collator, log_path, f"train {model_display_name(base)}", progress)
    trainer.add_callback(callback)

    started = time.perf_counter()
    trainer.train(resume_from_checkpoint=str(checkpoints[-1]) if run_state else None)
    elapsed = time.perf_counter() - started
    step = trainer.state.global_step
    if callback.stopped:
        return {"stopped": True, "steps": step, "total_steps": total_steps, "counts": counts,
                "checkpoint": str(out / "checkpoints" / f"checkpoint-{step}")}

    from accelerate.utils import gather_object

    skipped = gather_object(collator.skipped) if processes > 1 else collator.skipped
    summary = {
        "trained": True, "base": str(base), "data": str(data_dir), "options": asdict(opts), "counts": counts,
        "steps": step, "micro_batches": trainer.micro, "seconds": round(elapsed, 1),
        "first_loss": trainer.first_loss, "final_loss": trainer.running,
        "skipped_records": len(skipped), "system_prompt": opts.system_prompt,
        "dataset_manifest_seed": manifest.get("seed"),
        "kernels": kernel_path(device),
        # the policy draws its boxes at this size in closed loop, as the training images had them,
        # and marks and grounds with the dataset's labeler settings (min_visible, max_marked, zones)
        "image_size": first_image_size(samples),
        "labeler": (manifest.get("configuration") or {}).get("labeler"),
        "trained_on": trained_on(records, read_marker(opts.model) if opts.model != TINY else None),
    }
    if opts.model != TINY:
        summary["name"] = f"{Path(opts.model).name} fine-tuned on {data_dir.name}"
        summary["kind"] = "checkpoint"
    else:
        summary.update({"kind": "tiny", "name": "tiny-llava-onevision (fine-tuned)"})
        summary["tiny_config"] = read_marker(base).get("tiny_config")
    trainer.accelerator.wait_for_everyone()
    if not main:   # every process returns the summary; process 0 alone writes the model
        return {**summary, "process": args.process_index}
    model = trainer.accelerator.unwrap_model(trainer.model)
    model.eval()
    final = model
    if opts.lora:   # the adapter alone too, loadable as a model folder (vlm:OUT/adapter, serve OUT/adapter)
        for adapter in model.peft_config.values():   # its base by absolute path: it loads from any directory
            adapter.base_model_name_or_path = str(Path(base).resolve())
        model.save_pretrained(out / "adapter")
        processor.save_pretrained(out / "adapter")
        write_marker(out / "adapter", summary)
        final = model.merge_and_unload()
    final.save_pretrained(out)
    processor.save_pretrained(out)
    follow_umask(out)    # safetensors writes the weights 0600
    write_marker(out, summary)
    run.finish(out)
    if skipped:
        (out / "skipped_records.txt").write_text("\n".join(skipped) + "\n")
    shutil.rmtree(out / "checkpoints", ignore_errors=True)  # the run finished: the model is the result
    return summary
