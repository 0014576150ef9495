"""Pinned behaviour before the package redesign: every expected value below is a LITERAL captured
from the code at commit dba42a4 (never recomputed through the code under test), so that moving
modules around can be shown to change nothing a user or an old result depends on: evaluation
episode seeds, config hashes, run-directory names, and the file formats of a run directory.

A failure here means the redesign changed behaviour, not that the literal is stale: only update a
value on purpose, with a note of what old results it invalidates.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
import yaml
from conftest import TINY_MODEL

from m3l.catalog import CONDITION_SEED_CODES
from m3l.evaluation.evaluate import COLUMNS, EVAL_FILE, PROVENANCE_FILE, evaluate_run, spec_hash
from m3l.evaluation.protocol import episode_seed
from m3l.runs.checkpoint import (
    FORMAT,
    LEGACY_FORMAT,
    REQUIRED,
    STEP_RE,
    checkpoint_path,
    list_checkpoints,
    load_checkpoint,
)
from m3l.runs.train import LOG_COLUMNS, RECORD_KEYS, derived_seed, train_run
from m3l.spec.load import load_spec, parse_spec
from m3l.spec.schema import config_hash

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"

EPISODE_SEEDS = {  # (base, run_seed, condition, episode) -> reset seed
    (100000, 0, "test", 0): 744183438,
    (100000, 0, "train", 0): 4092930211,
    (100000, 0, "test", 1): 2152820135,
    (100000, 0, "train", 1): 2142697909,
    (100000, 0, "test", 24): 3412539034,
    (100000, 0, "train", 24): 1739393228,
    (100000, 1, "test", 0): 3711588123,
    (100000, 1, "train", 0): 3730646028,
    (100000, 3, "test", 0): 3018722531,
    (100000, 3, "test", 1): 1207089021,
    (100000, 3, "train", 0): 568870937,
    (100000, 3, "train", 1): 3141929450,
    (100000, 4, "test", 24): 951247715,
    (100000, 4, "train", 24): 264146851,
    (0, 0, "test", 0): 2968811710,
    (0, 0, "train", 0): 3831201730,
    (7, 2, "test", 5): 1216430256,
    (7, 2, "train", 5): 804670944,
}

CONFIG_HASHES = {  # spec file -> {run id: config hash}, in the order Spec.runs() lists them
    # smoke and smoke_framestack: every task on its fast render path since 2026-12-20 (smoke.yaml
    # task_overrides: insertion look fast, door antialias off, hand image_mode fast); smoke results
    # made before are stale and retrain, as they should: their env kwargs differ.
    "smoke": {
        "insertion/m3l/seed0": "6e86b0bd8409c482",
        "insertion/m3l/seed1": "65b45a36b06fb1f6",
        "insertion/m3l_vision_policy/seed0": "5c2063cb0b812fe3",
        "insertion/m3l_vision_policy/seed1": "4f5e61b604f585ed",
        "insertion/sequential/seed0": "12eab7ebba5cde57",
        "insertion/sequential/seed1": "bcda31a351577469",
        "insertion/vision_only/seed0": "33161cf3cd2ac2e9",
        "insertion/vision_only/seed1": "2783c227048b4c4a",
        "insertion/end_to_end/seed0": "e3347fd946901fed",
        "insertion/end_to_end/seed1": "c550776e3dd37413",
        "door/m3l/seed0": "f605bd01142c1d02",
        "door/m3l/seed1": "42ba28bf99b3455a",
        "door/m3l_vision_policy/seed0": "b63321e4582bc9c6",
        "door/m3l_vision_policy/seed1": "f43e3a0c86e1d9e0",
        "door/sequential/seed0": "c7e78f2b99866098",
        "door/sequential/seed1": "09905098aa85696d",
        "door/vision_only/seed0": "a5af475b9b29c353",
        "door/vision_only/seed1": "233b4efbaac2171b",
        "door/end_to_end/seed0": "1222a2db45ac825e",
        "door/end_to_end/seed1": "c201b3544a331f05",
        "hand/m3l/seed0": "adeb78b90f31b614",
        "hand/m3l/seed1": "527c3b5c9162dfe4",
        "hand/m3l_vision_policy/seed0": "c667c1bebecae554",
        "hand/m3l_vision_policy/seed1": "5d92e1a54f5cf6ad",
        "hand/sequential/seed0": "98dde9a0e6df5dbf",
        "hand/sequential/seed1": "cffef517bc2d59b8",
        "hand/vision_only/seed0": "eb0fb73b33a7aa93",
        "hand/vision_only/seed1": "fdff564a8735ae5e",
        "hand/end_to_end/seed0": "8745113e78ad145d",
        "hand/end_to_end/seed1": "a86423d8b6212894",
    },
    "paper": {
        "insertion/m3l/seed0": "25968414776cf3b5",
        "insertion/m3l/seed1": "11cc563d03a076f3",
        "insertion/m3l/seed2": "e9e424e6e31141d3",
        "insertion/m3l/seed3": "75f7aee1779a94b2",
        "insertion/m3l/seed4": "fbf927655d5c9627",
        "insertion/m3l_vision_policy/seed0": "544ea5b054c3cc9b",
        "insertion/m3l_vision_policy/seed1": "c873acd89d6d774f",
        "insertion/m3l_vision_policy/seed2": "9dfa2d4a30bdaa75",
        "insertion/m3l_vision_policy/seed3": "0c003ab00addcd66",
        "insertion/m3l_vision_policy/seed4": "d74f58687bde118f",
        "insertion/sequential/seed0": "fe21fd4142dfb70a",
        "insertion/sequential/seed1": "4d96d0e1841512c4",
        "insertion/sequential/seed2": "b374e84a802e21fe",
        "insertion/sequential/seed3": "6f41dfdfc81a32a2",
        "insertion/sequential/seed4": "5fe689c2e7dfc4ad",
        "insertion/vision_only/seed0": "10a2bc245f5a9c20",
        "insertion/vision_only/seed1": "fa77a1deeb04f7d5",
        "insertion/vision_only/seed2": "e2503be8387656c5",
        "insertion/vision_only/seed3": "e002aed1053d679e",
        "insertion/vision_only/seed4": "c174677eb160dd65",
        "insertion/end_to_end/seed0": "42e08ae0237d5a51",
        "insertion/end_to_end/seed1": "105139aa8d6c26de",
        "insertion/end_to_end/seed2": "2de82974b711a984",
        "insertion/end_to_end/seed3": "9ad0033672b2f0af",
        "insertion/end_to_end/seed4": "46fdc7636335d80f",
        # door: the release's 31 x 31 pad boxes since 2026-12-20 (paper.yaml task_overrides.door.env);
        # every paper door run planned before used 32 x 32 and is stale, as it should be.
        "door/m3l/seed0": "daeb91bde04d630d",
        "door/m3l/seed1": "451b9fdd3bfddc0d",
        "door/m3l/seed2": "5e27ba1f0e21bdcc",
        "door/m3l/seed3": "6d2337cbef6402b4",
        "door/m3l/seed4": "3d7583c494dbed53",
        "door/m3l_vision_policy/seed0": "c8ac754fe9a5d711",
        "door/m3l_vision_policy/seed1": "cd4237a91f7a7089",
        "door/m3l_vision_policy/seed2": "f83c3368a5af9a72",
        "door/m3l_vision_policy/seed3": "d830b1cff3172785",
        "door/m3l_vision_policy/seed4": "7a129eb043aff016",
        "door/sequential/seed0": "c35807677b0f619e",
        "door/sequential/seed1": "d7178fa1a3394eb5",
        "door/sequential/seed2": "98fb01935a630fde",
        "door/sequential/seed3": "ecd4fb9334bce608",
        "door/sequential/seed4": "04f87ba0ff6bad39",
        "door/vision_only/seed0": "60a367abd8f10406",
        "door/vision_only/seed1": "83c98e327e5339a2",
        "door/vision_only/seed2": "f3f5c16d5747a8db",
        "door/vision_only/seed3": "487e49dc579b9112",
        "door/vision_only/seed4": "19850aa5e223f66a",
        "door/end_to_end/seed0": "a1f2e2392cba0ada",
        "door/end_to_end/seed1": "4fdb96ee3c2057d3",
        "door/end_to_end/seed2": "1722032b8dfa0f95",
        "door/end_to_end/seed3": "24e12534fbd9e192",
        "door/end_to_end/seed4": "560d84c035fbabb3",
        "hand/m3l/seed0": "4c700143e78ae0eb",
        "hand/m3l/seed1": "428b3fbdd3fe2cb2",
        "hand/m3l/seed2": "d895a54c23f3bbb7",
        "hand/m3l/seed3": "0876f27e52f3ff73",
        "hand/m3l/seed4": "74f74f4fb9a0d893",
        "hand/m3l_vision_policy/seed0": "f96022d94873a396",
        "hand/m3l_vision_policy/seed1": "0321de654879bb13",
        "hand/m3l_vision_policy/seed2": "07d584ca75402e01",
        "hand/m3l_vision_policy/seed3": "a7561e0e91e58350",
        "hand/m3l_vision_policy/seed4": "2f52092ee3f78299",
        "hand/sequential/seed0": "5f97b7f22af489f0",
        "hand/sequential/seed1": "a186e0d675cd2bb3",
        "hand/sequential/seed2": "82bdb4fbf01f76a7",
        "hand/sequential/seed3": "9a85bb003f847110",
        "hand/sequential/seed4": "6abf206a0e790498",
        "hand/vision_only/seed0": "982f80f6779c97c8",
        "hand/vision_only/seed1": "9eda897272ee2dec",
        "hand/vision_only/seed2": "bef532ef5ab7c082",
        "hand/vision_only/seed3": "be293cf94f0ea70e",
        "hand/vision_only/seed4": "2436b3338eecd2f7",
        "hand/end_to_end/seed0": "24706897e1cb3254",
        "hand/end_to_end/seed1": "94c333f3a3afb7a0",
        "hand/end_to_end/seed2": "e301cfa0e8d52b2b",
        "hand/end_to_end/seed3": "4b14300cbebb3fbb",
        "hand/end_to_end/seed4": "a5b4248de8369f8d",
    },
    "smoke_framestack": {
        "insertion/m3l/k1/seed0": "4241ee486c0e3b98",
        "insertion/m3l/k4/seed0": "8892f9851d00fdac",
    },
    "framestack": {
        "insertion/m3l/k1/seed0": "eacd15082dc1955b",
        "insertion/m3l/k1/seed1": "e5d78e602090db5f",
        "insertion/m3l/k1/seed2": "fe0e5f0d5ef8a6a4",
        "insertion/m3l/k1/seed3": "df4b17bf5a2928df",
        "insertion/m3l/k1/seed4": "cc3c9244fdf5b426",
        "insertion/m3l/k2/seed0": "b9b88d53bca5a083",
        "insertion/m3l/k2/seed1": "a1fe3a961f6b8193",
        "insertion/m3l/k2/seed2": "807a3294fc31595e",
        "insertion/m3l/k2/seed3": "14386f9701f551ad",
        "insertion/m3l/k2/seed4": "83b0b2bf7b9f4a44",
        "insertion/m3l/k4/seed0": "103026b4e34d0af9",
        "insertion/m3l/k4/seed1": "ca70e66165ad5742",
        "insertion/m3l/k4/seed2": "3bf7094e3d0885f6",
        "insertion/m3l/k4/seed3": "57228efa8079b901",
        "insertion/m3l/k4/seed4": "5011e442f01ba6a9",
    },
    "cpu_insertion_ladder": {
        "insertion/m3l/under_start/seed0": "edb1f90a823d8e80",
        "insertion/m3l/near/seed0": "1e78e38324525589",
        "insertion/m3l/mid/seed0": "445fc17732472a7d",
        "insertion/m3l/paper/seed0": "e882ed4778ebfa8d",
        "insertion/m3l/near_separate/seed0": "7a3fed2c609ce589",
    },
    "cpu_insertion": {
        "insertion/m3l/seed0": "f94429bd597fea89",
        "insertion/vision_only/seed0": "7646dc6354c2ca49",
    },
    "cpu_door": {
        "door/m3l/seed0": "cd9004855ee2a2e9",
        "door/vision_only/seed0": "26df3ff2dde6cc13",
    },
    "cpu_hand": {
        "hand/m3l/seed0": "de68a10f0b6f1094",
        "hand/vision_only/seed0": "dc29968444c9965c",
    },
    # the look evidence specs (2026-12-20): their runs are trained across sessions and resumed,
    # so a changed hash would orphan a half-trained run
    "cpu_hand_look": {
        "hand/m3l/paper/seed0": "2c82905763e50ced",
        "hand/m3l/paper/seed1": "708d508a32bf69cb",
        "hand/m3l/paper/seed2": "0fa766f65b6a009a",
        "hand/m3l/remedy/seed0": "7b9c328bb386080f",
        "hand/m3l/remedy/seed1": "4570e60f65efd11a",
        "hand/m3l/remedy/seed2": "5f29e637f0302239",
        "hand/vision_only/paper/seed0": "14643e430c20fc0d",
        "hand/vision_only/paper/seed1": "b042e3cbc0d33496",
        "hand/vision_only/paper/seed2": "2500c50311e4d9f4",
        "hand/vision_only/remedy/seed0": "3c4ede0e9549f91e",
        "hand/vision_only/remedy/seed1": "b4722e2533457a23",
        "hand/vision_only/remedy/seed2": "d434b2660d529cc2",
    },
    "cpu_insertion_look": {
        "insertion/m3l/paper/seed0": "4637e8e97a91f363",
        "insertion/m3l/paper/seed1": "670632aa2c06d532",
        "insertion/m3l/paper/seed2": "b83f8c0470d05c23",
        "insertion/m3l/remedy/seed0": "1e91e330398bda35",
        "insertion/m3l/remedy/seed1": "2e17e5718bf77fba",
        "insertion/m3l/remedy/seed2": "455507abc53b9899",
        "insertion/m3l/reference/seed0": "7545c819de975186",
        "insertion/m3l/reference/seed1": "1b3b6cbaaf35c837",
        "insertion/m3l/reference/seed2": "5b45c205c437490d",
        "insertion/m3l/reference_grad/seed0": "4a85749ce036b16b",
        "insertion/m3l/reference_grad/seed1": "c42442f4471f6e83",
        "insertion/m3l/reference_grad/seed2": "0bfcfd371291f734",
        "insertion/vision_only/paper/seed0": "4396325a34104387",
        "insertion/vision_only/paper/seed1": "3003c94469a08327",
        "insertion/vision_only/paper/seed2": "808902b273cac9b0",
        "insertion/vision_only/remedy/seed0": "9d9e886db1d2dc3f",
        "insertion/vision_only/remedy/seed1": "762dbbed97486b75",
        "insertion/vision_only/remedy/seed2": "543c15c464b97625",
        "insertion/vision_only/reference/seed0": "7f0ae6f146822124",
        "insertion/vision_only/reference/seed1": "495c86259d0d799b",
        "insertion/vision_only/reference/seed2": "842d80ac51bb0c7b",
        "insertion/vision_only/reference_grad/seed0": "8787685ac876a85a",
        "insertion/vision_only/reference_grad/seed1": "12df68153c0a6b44",
        "insertion/vision_only/reference_grad/seed2": "2f97c44c2f4349b6",
    },
    "cpu_door_look": {
        "door/m3l/remedy/seed0": "f9342168d8b57f7b",
        "door/m3l/reference/seed0": "4ded277f3dae9329",
        "door/m3l/reference_grad/seed0": "7ba1d991beaa0275",
        "door/vision_only/remedy/seed0": "7f8cf72a1d578bbb",
        "door/vision_only/reference/seed0": "2924468f2df2ccf9",
        "door/vision_only/reference_grad/seed0": "dc0723bad0275b11",
    },
    "cpu_door_look_long": {
        "door/m3l/remedy/seed0": "eed6f47cb3adfd6d",
        "door/m3l/reference/seed0": "05189381dca05b3e",
        "door/m3l/reference_grad/seed0": "dce2c84d99b7113e",
        "door/vision_only/remedy/seed0": "076179dc0696b40c",
        "door/vision_only/reference/seed0": "4253553166ae5784",
        "door/vision_only/reference_grad/seed0": "b9a008200f7ac2dc",
    },
    # these three were captured at 865e14f, with the test that every shipped spec is pinned
    # (cpu_insertion_long's hash is the one its evidence run in docs/evidence/ is bound to)
    "cpu_insertion_long": {
        "insertion/m3l/seed0": "5a0d851903f79f0c",
    },
    "look_probes": {
        "insertion/m3l/baseline/seed0": "a6d12136f89aca7e",
        "insertion/m3l/feature_norm/seed0": "c52719b6319d50a1",
        "insertion/m3l/conv_scale/seed0": "3dcd2901fe4db84f",
        "insertion/m3l/conv_scale_feature_norm/seed0": "ee801dbbd894e5c5",
    },
    "cpu_insertion_look_long": {
        "insertion/m3l/paper/seed0": "465ae85bca32982d",
        "insertion/m3l/paper/seed1": "16efd86babeb2a0e",
        "insertion/m3l/paper/seed2": "1cc6f186ebed87a2",
        "insertion/m3l/remedy/seed0": "94f2fd85e0000faa",
        "insertion/m3l/remedy/seed1": "5b33b09c720b3038",
        "insertion/m3l/remedy/seed2": "2402dcdc2215289f",
        "insertion/m3l/reference/seed0": "c379b229fe6b426c",
        "insertion/m3l/reference/seed1": "0784bd26d13ba066",
        "insertion/m3l/reference/seed2": "6c1c89f2c1c3a1e0",
        "insertion/m3l/reference_grad/seed0": "c646c46eeb9809c5",
        "insertion/m3l/reference_grad/seed1": "694ad6b8b917a97b",
        "insertion/m3l/reference_grad/seed2": "edf583d9227b98f3",
        "insertion/vision_only/paper/seed0": "0d22d3a5324b7d16",
        "insertion/vision_only/paper/seed1": "610a288197cb522b",
        "insertion/vision_only/paper/seed2": "ee29aabe77566f7b",
        "insertion/vision_only/remedy/seed0": "4ef0faf9d3265528",
        "insertion/vision_only/remedy/seed1": "bb84d12da1e93a68",
        "insertion/vision_only/remedy/seed2": "ab5da2574cc24ab0",
        "insertion/vision_only/reference/seed0": "0b55622a107321aa",
        "insertion/vision_only/reference/seed1": "81f28ee62878c328",
        "insertion/vision_only/reference/seed2": "e1f82c89941b2e1b",
        "insertion/vision_only/reference_grad/seed0": "f79ec8fa518116fc",
        "insertion/vision_only/reference_grad/seed1": "0b427d084791c3ea",
        "insertion/vision_only/reference_grad/seed2": "a3b7ddbfb5b9f470",
    },
}

RUN_DIRS = {  # spec file -> run directories under results/, in the order Spec.runs() lists them
    "smoke": [
        "results/smoke/insertion/m3l/seed0",
        "results/smoke/insertion/m3l/seed1",
        "results/smoke/insertion/m3l_vision_policy/seed0",
        "results/smoke/insertion/m3l_vision_policy/seed1",
        "results/smoke/insertion/sequential/seed0",
        "results/smoke/insertion/sequential/seed1",
        "results/smoke/insertion/vision_only/seed0",
        "results/smoke/insertion/vision_only/seed1",
        "results/smoke/insertion/end_to_end/seed0",
        "results/smoke/insertion/end_to_end/seed1",
        "results/smoke/door/m3l/seed0",
        "results/smoke/door/m3l/seed1",
        "results/smoke/door/m3l_vision_policy/seed0",
        "results/smoke/door/m3l_vision_policy/seed1",
        "results/smoke/door/sequential/seed0",
        "results/smoke/door/sequential/seed1",
        "results/smoke/door/vision_only/seed0",
        "results/smoke/door/vision_only/seed1",
        "results/smoke/door/end_to_end/seed0",
        "results/smoke/door/end_to_end/seed1",
        "results/smoke/hand/m3l/seed0",
        "results/smoke/hand/m3l/seed1",
        "results/smoke/hand/m3l_vision_policy/seed0",
        "results/smoke/hand/m3l_vision_policy/seed1",
        "results/smoke/hand/sequential/seed0",
        "results/smoke/hand/sequential/seed1",
        "results/smoke/hand/vision_only/seed0",
        "results/smoke/hand/vision_only/seed1",
        "results/smoke/hand/end_to_end/seed0",
        "results/smoke/hand/end_to_end/seed1",
    ],
    "paper": [
        "results/paper/insertion/m3l/seed0",
        "results/paper/insertion/m3l/seed1",
        "results/paper/insertion/m3l/seed2",
        "results/paper/insertion/m3l/seed3",
        "results/paper/insertion/m3l/seed4",
        "results/paper/insertion/m3l_vision_policy/seed0",
        "results/paper/insertion/m3l_vision_policy/seed1",
        "results/paper/insertion/m3l_vision_policy/seed2",
        "results/paper/insertion/m3l_vision_policy/seed3",
        "results/paper/insertion/m3l_vision_policy/seed4",
        "results/paper/insertion/sequential/seed0",
        "results/paper/insertion/sequential/seed1",
        "results/paper/insertion/sequential/seed2",
        "results/paper/insertion/sequential/seed3",
        "results/paper/insertion/sequential/seed4",
        "results/paper/insertion/vision_only/seed0",
        "results/paper/insertion/vision_only/seed1",
        "results/paper/insertion/vision_only/seed2",
        "results/paper/insertion/vision_only/seed3",
        "results/paper/insertion/vision_only/seed4",
        "results/paper/insertion/end_to_end/seed0",
        "results/paper/insertion/end_to_end/seed1",
        "results/paper/insertion/end_to_end/seed2",
        "results/paper/insertion/end_to_end/seed3",
        "results/paper/insertion/end_to_end/seed4",
        "results/paper/door/m3l/seed0",
        "results/paper/door/m3l/seed1",
        "results/paper/door/m3l/seed2",
        "results/paper/door/m3l/seed3",
        "results/paper/door/m3l/seed4",
        "results/paper/door/m3l_vision_policy/seed0",
        "results/paper/door/m3l_vision_policy/seed1",
        "results/paper/door/m3l_vision_policy/seed2",
        "results/paper/door/m3l_vision_policy/seed3",
        "results/paper/door/m3l_vision_policy/seed4",
        "results/paper/door/sequential/seed0",
        "results/paper/door/sequential/seed1",
        "results/paper/door/sequential/seed2",
        "results/paper/door/sequential/seed3",
        "results/paper/door/sequential/seed4",
        "results/paper/door/vision_only/seed0",
        "results/paper/door/vision_only/seed1",
        "results/paper/door/vision_only/seed2",
        "results/paper/door/vision_only/seed3",
        "results/paper/door/vision_only/seed4",
        "results/paper/door/end_to_end/seed0",
        "results/paper/door/end_to_end/seed1",
        "results/paper/door/end_to_end/seed2",
        "results/paper/door/end_to_end/seed3",
        "results/paper/door/end_to_end/seed4",
        "results/paper/hand/m3l/seed0",
        "results/paper/hand/m3l/seed1",
        "results/paper/hand/m3l/seed2",
        "results/paper/hand/m3l/seed3",
        "results/paper/hand/m3l/seed4",
        "results/paper/hand/m3l_vision_policy/seed0",
        "results/paper/hand/m3l_vision_policy/seed1",
        "results/paper/hand/m3l_vision_policy/seed2",
        "results/paper/hand/m3l_vision_policy/seed3",
        "results/paper/hand/m3l_vision_policy/seed4",
        "results/paper/hand/sequential/seed0",
        "results/paper/hand/sequential/seed1",
        "results/paper/hand/sequential/seed2",
        "results/paper/hand/sequential/seed3",
        "results/paper/hand/sequential/seed4",
        "results/paper/hand/vision_only/seed0",
        "results/paper/hand/vision_only/seed1",
        "results/paper/hand/vision_only/seed2",
        "results/paper/hand/vision_only/seed3",
        "results/paper/hand/vision_only/seed4",
        "results/paper/hand/end_to_end/seed0",
        "results/paper/hand/end_to_end/seed1",
        "results/paper/hand/end_to_end/seed2",
        "results/paper/hand/end_to_end/seed3",
        "results/paper/hand/end_to_end/seed4",
    ],
    "smoke_framestack": [
        "results/smoke_framestack/insertion/m3l/k1/seed0",
        "results/smoke_framestack/insertion/m3l/k4/seed0",
    ],
    "framestack": [
        "results/framestack/insertion/m3l/k1/seed0",
        "results/framestack/insertion/m3l/k1/seed1",
        "results/framestack/insertion/m3l/k1/seed2",
        "results/framestack/insertion/m3l/k1/seed3",
        "results/framestack/insertion/m3l/k1/seed4",
        "results/framestack/insertion/m3l/k2/seed0",
        "results/framestack/insertion/m3l/k2/seed1",
        "results/framestack/insertion/m3l/k2/seed2",
        "results/framestack/insertion/m3l/k2/seed3",
        "results/framestack/insertion/m3l/k2/seed4",
        "results/framestack/insertion/m3l/k4/seed0",
        "results/framestack/insertion/m3l/k4/seed1",
        "results/framestack/insertion/m3l/k4/seed2",
        "results/framestack/insertion/m3l/k4/seed3",
        "results/framestack/insertion/m3l/k4/seed4",
    ],
    "cpu_insertion_ladder": [
        "results/cpu_insertion_ladder/insertion/m3l/under_start/seed0",
        "results/cpu_insertion_ladder/insertion/m3l/near/seed0",
        "results/cpu_insertion_ladder/insertion/m3l/mid/seed0",
        "results/cpu_insertion_ladder/insertion/m3l/paper/seed0",
        "results/cpu_insertion_ladder/insertion/m3l/near_separate/seed0",
    ],
    "cpu_insertion": [
        "results/cpu_insertion/insertion/m3l/seed0",
        "results/cpu_insertion/insertion/vision_only/seed0",
    ],
    "cpu_door": [
        "results/cpu_door/door/m3l/seed0",
        "results/cpu_door/door/vision_only/seed0",
    ],
    "cpu_hand": [
        "results/cpu_hand/hand/m3l/seed0",
        "results/cpu_hand/hand/vision_only/seed0",
    ],
    "cpu_hand_look": [
        "results/cpu_hand_look/hand/m3l/paper/seed0",
        "results/cpu_hand_look/hand/m3l/paper/seed1",
        "results/cpu_hand_look/hand/m3l/paper/seed2",
        "results/cpu_hand_look/hand/m3l/remedy/seed0",
        "results/cpu_hand_look/hand/m3l/remedy/seed1",
        "results/cpu_hand_look/hand/m3l/remedy/seed2",
        "results/cpu_hand_look/hand/vision_only/paper/seed0",
        "results/cpu_hand_look/hand/vision_only/paper/seed1",
        "results/cpu_hand_look/hand/vision_only/paper/seed2",
        "results/cpu_hand_look/hand/vision_only/remedy/seed0",
        "results/cpu_hand_look/hand/vision_only/remedy/seed1",
        "results/cpu_hand_look/hand/vision_only/remedy/seed2",
    ],
    "cpu_insertion_look": [
        "results/cpu_insertion_look/insertion/m3l/paper/seed0",
        "results/cpu_insertion_look/insertion/m3l/paper/seed1",
        "results/cpu_insertion_look/insertion/m3l/paper/seed2",
        "results/cpu_insertion_look/insertion/m3l/remedy/seed0",
        "results/cpu_insertion_look/insertion/m3l/remedy/seed1",
        "results/cpu_insertion_look/insertion/m3l/remedy/seed2",
        "results/cpu_insertion_look/insertion/m3l/reference/seed0",
        "results/cpu_insertion_look/insertion/m3l/reference/seed1",
        "results/cpu_insertion_look/insertion/m3l/reference/seed2",
        "results/cpu_insertion_look/insertion/m3l/reference_grad/seed0",
        "results/cpu_insertion_look/insertion/m3l/reference_grad/seed1",
        "results/cpu_insertion_look/insertion/m3l/reference_grad/seed2",
        "results/cpu_insertion_look/insertion/vision_only/paper/seed0",
        "results/cpu_insertion_look/insertion/vision_only/paper/seed1",
        "results/cpu_insertion_look/insertion/vision_only/paper/seed2",
        "results/cpu_insertion_look/insertion/vision_only/remedy/seed0",
        "results/cpu_insertion_look/insertion/vision_only/remedy/seed1",
        "results/cpu_insertion_look/insertion/vision_only/remedy/seed2",
        "results/cpu_insertion_look/insertion/vision_only/reference/seed0",
        "results/cpu_insertion_look/insertion/vision_only/reference/seed1",
        "results/cpu_insertion_look/insertion/vision_only/reference/seed2",
        "results/cpu_insertion_look/insertion/vision_only/reference_grad/seed0",
        "results/cpu_insertion_look/insertion/vision_only/reference_grad/seed1",
        "results/cpu_insertion_look/insertion/vision_only/reference_grad/seed2",
    ],
    "cpu_door_look": [
        "results/cpu_door_look/door/m3l/remedy/seed0",
        "results/cpu_door_look/door/m3l/reference/seed0",
        "results/cpu_door_look/door/m3l/reference_grad/seed0",
        "results/cpu_door_look/door/vision_only/remedy/seed0",
        "results/cpu_door_look/door/vision_only/reference/seed0",
        "results/cpu_door_look/door/vision_only/reference_grad/seed0",
    ],
    "cpu_door_look_long": [
        "results/cpu_door_look_long/door/m3l/remedy/seed0",
        "results/cpu_door_look_long/door/m3l/reference/seed0",
        "results/cpu_door_look_long/door/m3l/reference_grad/seed0",
        "results/cpu_door_look_long/door/vision_only/remedy/seed0",
        "results/cpu_door_look_long/door/vision_only/reference/seed0",
        "results/cpu_door_look_long/door/vision_only/reference_grad/seed0",
    ],
    # these three were captured at 865e14f, with the test that every shipped spec is pinned
    "cpu_insertion_long": [
        "results/cpu_insertion_long/insertion/m3l/seed0",
    ],
    "look_probes": [
        "results/look_probes/insertion/m3l/baseline/seed0",
        "results/look_probes/insertion/m3l/feature_norm/seed0",
        "results/look_probes/insertion/m3l/conv_scale/seed0",
        "results/look_probes/insertion/m3l/conv_scale_feature_norm/seed0",
    ],
    "cpu_insertion_look_long": [
        "results/cpu_insertion_look_long/insertion/m3l/paper/seed0",
        "results/cpu_insertion_look_long/insertion/m3l/paper/seed1",
        "results/cpu_insertion_look_long/insertion/m3l/paper/seed2",
        "results/cpu_insertion_look_long/insertion/m3l/remedy/seed0",
        "results/cpu_insertion_look_long/insertion/m3l/remedy/seed1",
        "results/cpu_insertion_look_long/insertion/m3l/remedy/seed2",
        "results/cpu_insertion_look_long/insertion/m3l/reference/seed0",
        "results/cpu_insertion_look_long/insertion/m3l/reference/seed1",
        "results/cpu_insertion_look_long/insertion/m3l/reference/seed2",
        "results/cpu_insertion_look_long/insertion/m3l/reference_grad/seed0",
        "results/cpu_insertion_look_long/insertion/m3l/reference_grad/seed1",
        "results/cpu_insertion_look_long/insertion/m3l/reference_grad/seed2",
        "results/cpu_insertion_look_long/insertion/vision_only/paper/seed0",
        "results/cpu_insertion_look_long/insertion/vision_only/paper/seed1",
        "results/cpu_insertion_look_long/insertion/vision_only/paper/seed2",
        "results/cpu_insertion_look_long/insertion/vision_only/remedy/seed0",
        "results/cpu_insertion_look_long/insertion/vision_only/remedy/seed1",
        "results/cpu_insertion_look_long/insertion/vision_only/remedy/seed2",
        "results/cpu_insertion_look_long/insertion/vision_only/reference/seed0",
        "results/cpu_insertion_look_long/insertion/vision_only/reference/seed1",
        "results/cpu_insertion_look_long/insertion/vision_only/reference/seed2",
        "results/cpu_insertion_look_long/insertion/vision_only/reference_grad/seed0",
        "results/cpu_insertion_look_long/insertion/vision_only/reference_grad/seed1",
        "results/cpu_insertion_look_long/insertion/vision_only/reference_grad/seed2",
    ],
}

DERIVED_SEEDS = {  # (seed, *purpose) -> seed
    (0, 1): 3964924996,
    (0, 2): 3141116543,
    (0, 3, 0): 2613022947,
    (1, 3, 0): 4010755824,
    (0, 3, 64): 2709355132,
    (4, 3, 100000): 3336680521,
}


SPEC_NAMES = list(CONFIG_HASHES)


def test_every_shipped_spec_is_pinned():
    """A spec in experiments/ without its literals here could change what its run directories are
    bound to unnoticed; a new spec's literals are captured from the code when it is added."""
    assert sorted(p.stem for p in EXPERIMENTS.glob("*.yaml")) == sorted(SPEC_NAMES) == sorted(RUN_DIRS)


# --- 1. seeds ---------------------------------------------------------------------------------------

def test_episode_seeds_are_pinned():
    """episode_seed(base, run_seed, condition, episode) is the reset seed of every evaluation
    episode (common random numbers across methods and checkpoints). A changed formula or a
    changed condition code (the condition enters as its code) would silently give every
    evaluation episode other starts, so new eval.csv files would no longer be comparable with
    old ones."""
    assert {key: episode_seed(*key) for key in EPISODE_SEEDS} == EPISODE_SEEDS
    assert all(type(episode_seed(*key)) is int for key in EPISODE_SEEDS)
    assert CONDITION_SEED_CODES == {"test": 0, "train": 1}  # they enter every seed above


def test_derived_seeds_are_pinned():
    """derived_seed seeds the rollout-buffer shuffling (purpose 1), the MAE masks (2) and the
    training envs after a (re)start at step N (3, N): a change would make a resumed run take
    other env streams than the run it resumes, and retrained runs differ from old ones."""
    assert {key: derived_seed(*key) for key in DERIVED_SEEDS} == DERIVED_SEEDS


# --- 2. config hashes --------------------------------------------------------------------------------

def test_config_hash_function_is_pinned():
    """config_hash (sha256 of the sorted-key JSON, 16 hex digits) is stored in config.yaml,
    done.json, eval.json and every checkpoint; another encoding would orphan every existing run
    directory and checkpoint (refused as 'created from a different config')."""
    assert config_hash({}) == "44136fa355b3678a"
    assert config_hash({"b": [1, 2.5, None], "a": "x", "c": {"z": True, "y": 1e-4}}) == "eccebe90f4d03a18"


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_config_hashes_of_every_run_of_the_shipped_specs(name):
    """The resolved RunConfig of every run of every experiments/*.yaml, by its hash: a changed
    default, precedence (task defaults < spec < task_overrides < variants), include merging or
    field set would change what an existing run directory is bound to, so every old run would be
    refused or retrained. The order is Spec.runs()'s, which numbers SLURM array tasks."""
    runs = load_spec(EXPERIMENTS / f"{name}.yaml").runs()
    hashes = {r.run_id: config_hash(r.to_dict()) for r in runs}
    assert list(hashes.items()) == list(CONFIG_HASHES[name].items())
    assert [r.config_hash() for r in runs] == list(CONFIG_HASHES[name].values())


def test_config_hashes_of_a_spec_that_sets_nothing():
    """The shipped specs set most fields explicitly (none of them depends on door's or hand's
    built-in task defaults), so this pins the schema defaults and TASK_DEFAULTS themselves: a
    spec that only names its runs must keep resolving to the same configs."""
    spec = parse_spec({"experiment": "defaults", "tasks": ["insertion", "door", "hand"],
                       "methods": ["m3l"], "seeds": [0]})
    assert {r.run_id: config_hash(r.to_dict()) for r in spec.runs()} == {
        "insertion/m3l/seed0": "e6839da0d9c703ec",
        "door/m3l/seed0": "6bad3c488bea27d3",
        "hand/m3l/seed0": "928cb224d297511f",
    }


# --- 3. run directories ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SPEC_NAMES)
def test_run_directories_of_the_shipped_specs(name):
    """results/<experiment>/<task>/<method>[/<variant>]/seed<k>: every stage (train, eval,
    aggregate, report, Snakemake targets) finds a run by this path, so a renamed path would
    silently lose every existing result (and retrain it elsewhere)."""
    runs = load_spec(EXPERIMENTS / f"{name}.yaml").runs()
    assert [r.run_dir("results").as_posix() for r in runs] == RUN_DIRS[name]
    assert [r.run_dir("/elsewhere").as_posix() for r in runs] == [
        "/elsewhere/" + d.removeprefix("results/") for d in RUN_DIRS[name]]


# --- 4. file formats: module constants ----------------------------------------------------------------

def test_file_format_constants_are_pinned():
    """The column lists and file names behind train_log.csv, eval.csv and eval.json, and the
    checkpoint format tag, name pattern and required keys: old files are read back by these
    (aggregation, resumption, evaluation), so a change would break every existing result."""
    # feature_spread (after std) was added by the look diagnostics, episodes and successes (after
    # success_rate) by the per-rollout episode counts: an old log resumed under this header gets
    # them empty (trainlog.truncate rewrites the header), readers go by name.
    assert LOG_COLUMNS == [
        "env_steps", "iteration", "episode_return", "episode_length", "success_rate", "episodes",
        "successes", "rep_loss",
        "rec_image", "rec_tactile", "pg_loss", "value_loss", "entropy_loss", "approx_kl",
        "clip_fraction", "explained_variance", "std", "feature_spread", "fps", "rollout_fps",
        "update_seconds", "wall_time",
    ]
    assert COLUMNS == ["task", "method", "seed", "checkpoint_step", "condition", "episode", "return",
                       "success", "length", "frame_stack", "deterministic", "episode_seed"]
    assert (EVAL_FILE, PROVENANCE_FILE) == ("eval.csv", "eval.json")
    assert RECORD_KEYS == ("config_hash", "devices_used")
    assert (FORMAT, LEGACY_FORMAT) == ("m3l-checkpoint-v2", "m3l-checkpoint-v1")
    assert REQUIRED == ("format", "config", "config_hash", "num_timesteps", "policy", "optimizers",
                        "vecnormalize", "rng", "spaces", "complete")
    assert STEP_RE.pattern == r"^step_(\d+)\.pt$"
    assert checkpoint_path("results/x/fake/m3l/seed0", 3_000_000).as_posix() == (
        "results/x/fake/m3l/seed0/checkpoints/step_3000000.pt")


# --- 4. file formats: one real tiny run ----------------------------------------------------------------

@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """One tiny run on the fake task of tests/fakes.py (registered by conftest), trained and
    evaluated as tests/test_evaluate.py does: 2 checkpoints (steps 32 and 64), 2 episodes per
    checkpoint and condition. About 2 s on one core."""
    spec = parse_spec({
        "experiment": "pinned", "tasks": ["fake"], "methods": ["m3l"], "seeds": [3],
        "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": 1, "total_steps": 64,
                  "checkpoint_every": 32, "torch_threads": 1},
        "model": dict(TINY_MODEL), "env": {"vec_env": "dummy", "max_episode_steps": 12},
        "eval": {"checkpoints": 4, "episodes": 2, "conditions": ["test", "train"]},
    })
    cfg = spec.runs()[0]
    root = tmp_path_factory.mktemp("pinned")
    run_dir = cfg.run_dir(root / "results")
    train_run(cfg, run_dir, progress=False)
    evaluate_run(cfg, run_dir, spec.eval, spec_digest=spec_hash(spec))
    return cfg, root, run_dir


def test_real_run_directory_and_its_files(real_run):
    """Where a real run lands and what it leaves there: a renamed or missing file would make
    every later stage (resume, evaluation, aggregation, --skip-evaluated) miss old runs."""
    cfg, root, run_dir = real_run
    assert run_dir.relative_to(root).as_posix() == "results/pinned/fake/m3l/seed3"
    assert cfg.config_hash() == "7f170bb86b7c8172"  # the fake task's tiny config, as resolved today
    files = sorted(p.relative_to(run_dir).as_posix() for p in run_dir.rglob("*") if p.is_file())
    events = [f for f in files if f.startswith("events.out.tfevents.")]  # name has host and time
    assert len(events) == 1
    assert [f for f in files if f not in events] == [
        "checkpoints/step_32.pt", "checkpoints/step_64.pt", "config.yaml", "done.json", "eval.csv",
        "eval.json", "train_log.csv"]


def test_real_train_log_header(real_run):
    """train_log.csv's columns in order: aggregation and the learning-curve figures read old logs
    by these names, and a resumed run appends rows under the header it wrote first."""
    _, _, run_dir = real_run
    with open(run_dir / "train_log.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == [  # feature_spread, episodes, successes: added later (see above)
        "env_steps", "iteration", "episode_return", "episode_length", "success_rate", "episodes",
        "successes", "rep_loss",
        "rec_image", "rec_tactile", "pg_loss", "value_loss", "entropy_loss", "approx_kl",
        "clip_fraction", "explained_variance", "std", "feature_spread", "fps", "rollout_fps",
        "update_seconds", "wall_time",
    ]
    assert [(r[0], r[1]) for r in rows[1:]] == [("32", "1"), ("64", "2")]


def test_real_eval_csv_columns_and_episode_seeds(real_run):
    """eval.csv's columns in order, and the episode seeds it records: the same four seeds for
    both checkpoints (common random numbers), EPISODE_SEEDS's literals for run seed 3."""
    _, _, run_dir = real_run
    with open(run_dir / "eval.csv", newline="") as f:
        header = next(csv.reader(f))
    assert header == ["task", "method", "seed", "checkpoint_step", "condition", "episode", "return",
                      "success", "length", "frame_stack", "deterministic", "episode_seed"]
    with open(run_dir / "eval.csv", newline="") as f:
        rows = [(r["checkpoint_step"], r["condition"], r["episode"], r["episode_seed"])
                for r in csv.DictReader(f)]
    assert rows == [
        ("32", "test", "0", "3018722531"), ("32", "test", "1", "1207089021"),
        ("32", "train", "0", "568870937"), ("32", "train", "1", "3141929450"),
        ("64", "test", "0", "3018722531"), ("64", "test", "1", "1207089021"),
        ("64", "train", "0", "568870937"), ("64", "train", "1", "3141929450"),
    ]


def test_real_done_json_keys(real_run):
    """done.json marks a finished run (training skips it, evaluation requires it); its keys and
    its checkpoint path are read back by evaluation and the DAG, so old runs depend on them."""
    _, _, run_dir = real_run
    done = json.loads((run_dir / "done.json").read_text())
    assert sorted(done) == ["checkpoint", "config_hash", "env_steps", "finished_at", "resumed_from",
                            "run_id"]
    assert {k: done[k] for k in ("checkpoint", "config_hash", "env_steps", "resumed_from", "run_id")} == {
        "checkpoint": "checkpoints/step_64.pt", "config_hash": "7f170bb86b7c8172", "env_steps": 64,
        "resumed_from": None, "run_id": "fake/m3l/seed3"}


def test_real_eval_json_keys(real_run):
    """eval.json is the provenance of an evaluation and --skip-evaluated's up-to-date check;
    renamed keys would make every old evaluation look stale (or unreadable by the report)."""
    _, _, run_dir = real_run
    prov = json.loads((run_dir / "eval.json").read_text())
    # "look" (the look diagnostics, one entry per checkpoint and condition) is new; old files
    # without it are read as "not measured" by the report (m3l.tables.look).
    assert sorted(prov) == [
        "checkpoints", "config_hash", "device", "eval", "eval_hash", "eval_precision", "experiment",
        "finished_at", "git", "host", "look", "method", "n_rows", "packages", "run_id", "seconds",
        "seed", "spec_hash", "task", "train_precision"]
    assert [(e["checkpoint_step"], e["condition"]) for e in prov["look"]] == [
        (32, "test"), (32, "train"), (64, "test"), (64, "train")]
    assert sorted(prov["look"][0]) == ["action_spread", "checkpoint_step", "condition", "feature_spread",
                                       "open_loop", "probe_r2", "states", "value_ev"]
    assert sorted(prov["device"]) == ["cuda_build", "device", "name", "precision", "requested",
                                      "threads", "torch"]
    assert [sorted(c) for c in prov["checkpoints"]] == [["file", "sha256", "step"]] * 2
    assert [(c["file"], c["step"]) for c in prov["checkpoints"]] == [
        ("checkpoints/step_32.pt", 32), ("checkpoints/step_64.pt", 64)]
    assert sorted(prov["git"]) == ["commit", "dirty", "dirty_files"]
    assert sorted(prov["eval"]) == ["checkpoints", "conditions", "deterministic", "device",
                                    "episodes", "require_done", "seed"]
    assert (prov["config_hash"], prov["n_rows"], prov["eval_precision"]) == ("7f170bb86b7c8172", 8, "fp32")


def test_real_config_yaml_keys(real_run):
    """config.yaml binds a run directory to its config: its top-level keys (in order) and the
    train/model/env fields are what a later run compares against; a renamed or reordered field
    would refuse every old run directory as 'created from a different config'."""
    _, _, run_dir = real_run
    stored = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert list(stored) == ["experiment", "task", "method", "seed", "train", "model", "env",
                            "config_hash", "devices_used"]
    assert list(stored["train"]) == [
        "n_envs", "rollout", "batch_size", "n_epochs", "learning_rate", "lr_schedule", "gamma",
        "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "target_kl",
        "normalize_reward", "mask_ratio", "beta_tactile", "rec_loss", "update", "rep_steps",
        "frame_stack", "total_steps", "checkpoint_every", "micro_batch", "tactile_dtype", "device",
        "amp", "torch_threads"]
    assert list(stored["model"]) == [
        "dim", "depth", "heads", "mlp_dim", "decoder_dim", "decoder_depth", "decoder_heads",
        "decoder_mlp_dim", "policy_layers", "actor_critic_layers", "net_arch", "log_std_init"]
    assert list(stored["env"]) == ["pad_resolution", "max_episode_steps", "vec_env", "start_method",
                                   "kwargs"]
    assert stored["config_hash"] == "7f170bb86b7c8172"
    assert [list(d) for d in stored["devices_used"]] == [
        ["from_step", "device", "name", "requested", "torch", "cuda_build", "threads", "precision"]]


def test_real_checkpoint_names_and_payload_keys(real_run):
    """Checkpoints are checkpoints/step_<N>.pt holding a fixed set of top-level keys: resumption
    and evaluation load old checkpoints by this name and these keys (a change breaks every
    existing checkpoint). Read both raw (torch.load, weights_only) and through load_checkpoint."""
    _, _, run_dir = real_run
    paths = list_checkpoints(run_dir)
    assert [p.relative_to(run_dir).as_posix() for p in paths] == [
        "checkpoints/step_32.pt", "checkpoints/step_64.pt"]
    # "envs" (each env's half-finished episode and the rollout's edge, m3l.runs.resume) was added
    # for exact resume; it is optional on load, so older checkpoints without it still resume.
    keys = ["complete", "config", "config_hash", "envs", "episode_num", "format", "iteration", "n_updates",
            "num_timesteps", "optimizers", "policy", "rng", "saved_at", "spaces", "vecnormalize"]
    raw = torch.load(paths[-1], weights_only=True)
    assert sorted(raw) == keys
    assert raw["format"] == "m3l-checkpoint-v2"
    payload = load_checkpoint(paths[-1])
    assert sorted(payload) == keys
    assert (payload["num_timesteps"], payload["iteration"], payload["config_hash"]) == (
        64, 2, "7f170bb86b7c8172")
    assert sorted(payload["optimizers"]) == ["mae", "policy"]
    assert sorted(payload["vecnormalize"]) == ["obs_rms", "ret_rms", "training"]
    assert sorted(payload["spaces"]) == ["action", "observation"]
    # "cuda" is added only where CUDA is available (the one machine-dependent key)
    assert sorted(set(payload["rng"]) - {"cuda"}) == ["buffer", "mae", "numpy", "python", "torch"]
