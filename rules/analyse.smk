rule analyse:
    input:
        planes=f"{RESULTS}/{{site}}/segment/planes.parquet",
    output:
        sets=f"{RESULTS}/{{site}}/analyse/sets.parquet",
        spacing=f"{RESULTS}/{{site}}/analyse/spacing.parquet",
    log:
        f"{LOGS}/{{site}}/analyse.log",
    benchmark:
        f"{BENCH}/{{site}}/analyse.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    params:
        cfg=config["analyse"],
    script:
        "../scripts/analyse.py"
