rule roi:
    input:
        cloud=f"{RESULTS}/{{site}}/cloud.laz",
        stats=f"{RESULTS}/{{site}}/cloud_stats.parquet",
        detections=f"{RESULTS}/{{site}}/detect/detections.parquet",
        cameras=f"{RESULTS}/{{site}}/register/cameras_world.parquet",
    output:
        rois=f"{RESULTS}/{{site}}/roi/rois.parquet",
        members=f"{RESULTS}/{{site}}/roi/members.parquet",
    log:
        f"{LOGS}/{{site}}/roi.log",
    benchmark:
        f"{BENCH}/{{site}}/roi.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=get_segment_mem_mb,
        runtime=60,
    params:
        cfg=config["roi"],
    script:
        "../scripts/roi.py"
