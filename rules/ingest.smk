rule ingest:
    input:
        cloud=get_cloud,
    output:
        cloud=f"{RESULTS}/{{site}}/cloud.laz",
        stats=f"{RESULTS}/{{site}}/cloud_stats.parquet",
    log:
        f"{LOGS}/{{site}}/ingest.log",
    benchmark:
        f"{BENCH}/{{site}}/ingest.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 2
    resources:
        mem_mb=get_ingest_mem_mb,
        runtime=60,
    params:
        cfg=config["ingest"],
    script:
        "../scripts/ingest.py"
