# Stage: the embedded base model, pre-trained once on the general synthetic corpus (copying, comparing,
# key-value/JSON reading, scene descriptions, toy tool calls; no benchmark question) within the profile's
# CPU budget, and probed by free generation. Every trained variant starts from {R}/base_model/. A run cut
# short resumes from its checkpoint/. Profiles with a pretrained policy (paper) have no such stage.
# Torch threads come from the profile (base_model.num_threads). The default takes one core of a 2-core machine: on
# a quiet host two threads spent the CPU budget in 0.56-0.67x the wall time for ~17% fewer steps (benchmarks/
# bench_base_threads.py), but on the shared host of Dec 21 one thread made more steps a minute than two (~80 against
# ~60), and the skill phase 1 needs comes late in the budget. The jobs that do not need the base (tool models,
# universal and mock-robot traces) take the core it leaves. The budget is in CPU seconds, so a loaded machine slows
# the stage without changing what it learns.

if not PROFILE.policy.get("pretrained"):

    rule base_model:
        output:
            model=f"{R}/base_model/config.json",
            probe=f"{R}/base_model/probe.json",
        params:
            # the sections that decide what the base learns: editing one reruns the stage (and all that follows)
            config=sections_json(PROFILE, "base_model", "policy"),
        threads: BASE_THREADS
        priority: 10  # the head of the critical path: start it before the jobs that run beside it
        log:
            f"{R}/logs/base_model.log",
        benchmark:
            f"{R}/benchmarks/base_model/base_model.tsv"
        shell:
            "{SPACETOOLS} policy pretrain-base --profile {PROFILE_FILE} --out {R}/base_model --quiet "
            "> {log} 2>&1"
