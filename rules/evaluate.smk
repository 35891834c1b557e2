rule evaluate:
    input:
        labels=f"{RESULTS}/{{site}}/segment/labels.laz",
        planes=f"{RESULTS}/{{site}}/segment/planes.parquet",
        sets=f"{RESULTS}/{{site}}/analyse/sets.parquet",
        truth=get_truth,
    output:
        metrics=f"{RESULTS}/{{site}}/evaluate/metrics.json",
    log:
        f"{LOGS}/{{site}}/evaluate.log",
    benchmark:
        f"{BENCH}/{{site}}/evaluate.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=get_evaluate_mem_mb,
        runtime=30,
    params:
        cfg=config["evaluate"],
    script:
        "../scripts/evaluate.py"
