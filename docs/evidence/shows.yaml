# One sentence per committed run for the "what it shows" column of docs/evidence/README.md
# (scripts/evidence_table.py builds every other column from the files themselves).
cpu_insertion/insertion_m3l_seed0: "returns rise but nothing inserts: an open-loop aim, the features vary by 1e-4 across states (feature_probe.txt)"
cpu_insertion/insertion_vision_only_seed0: "the same budget without touch: the same blind features, the same 0%"
cpu_insertion/run1_12k_std1/insertion_m3l_seed0: "the release's std 1 at 12k steps: exploration noise alone is not what limits it"
cpu_hand/hand_m3l_seed0: "returns rise (-130 -> -69, best +9) but the features barely grow (5e-3): open-loop, no evaluation success"
cpu_hand/hand_vision_only_seed0: "the first hand successes of this harness, same budget as M3L: its features grew 28x and its actions began to follow the state"
cpu_insertion_ladder/insertion_m3l_under_start_seed0: "EXTRA, easier than the paper's task (hole under the start): the descent is being learned, nothing inserts yet"
cpu_insertion_ladder/insertion_m3l_near_seed0: "EXTRA, easier than the paper's task (5 mm of hole noise): as under_start"
cpu_insertion_ladder/insertion_m3l_near_separate_seed0: "EXTRA, easier task; the hand's n = 16 MAE schedule: reconstruction 2.3x lower, critic explained variance 0.036 (60x), no insertion yet"
cpu_door/door_m3l_seed0: "holds and turns the handle (episodes 71 -> 128 steps), never opens: its features carry the angles (linear probe R^2 0.95) at 2e-3 of their size, too small for the heads yet"
cpu_door/door_vision_only_seed0: "the first door openings of this harness, 1-2% of training episodes (stochastic); none deterministic; its features probe at R^2 0.61"
cpu_insertion_long/insertion_m3l_seed0: "the first M3L insertions of this harness, on the paper's task: 11-15% of training episodes, 1 of 20 deterministic in each condition; still open-loop (features vary by 3e-4, critic blind)"
