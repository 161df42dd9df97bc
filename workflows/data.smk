# Stage: synthetic scenes and the benchmark splits (train / test / ood) with their data cards.

rule data_split:
    output:
        records=f"{R}/data/{{split}}/records.parquet",
        card=f"{R}/data/{{split}}/data_card.json",
    log:
        f"{R}/logs/data/{{split}}.log",
    benchmark:
        f"{R}/benchmarks/data/data_split-{{split}}.tsv"
    wildcard_constraints:
        split="train|test|ood",
    params:
        config=sections_json(PROFILE, "data", "seed"),  # an edit regenerates the splits
    shell:
        "{SPACETOOLS} scenes generate --profile {PROFILE_FILE} --split {wildcards.split} "
        "--out {R}/data > {log} 2>&1"
