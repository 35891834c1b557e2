rule analyse:
    input:
        planes=f"{RESULTS}/{{site}}/segment/planes.parquet",
        stats=f"{RESULTS}/{{site}}/cloud_stats.parquet",
    output:
        sets=f"{RESULTS}/{{site}}/analyse/sets.parquet",
        spacing=f"{RESULTS}/{{site}}/analyse/spacing.parquet",
        kinematics=f"{RESULTS}/{{site}}/analyse/kinematics.parquet",
        wedges=f"{RESULTS}/{{site}}/analyse/wedges.parquet",
        stereonet_svg=f"{RESULTS}/{{site}}/analyse/stereonet.svg",
        stereonet_png=f"{RESULTS}/{{site}}/analyse/stereonet.png",
        rose_svg=f"{RESULTS}/{{site}}/analyse/rose.svg",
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
        slope=get_slope,
    script:
        "../scripts/analyse.py"
