# Conda environment for clusters that run `snakemake --sdm conda`.
# Same pins as envs/requirements.txt (tests/test_envs.py checks); PDAL's C++ library and its
# Python bindings come from conda-forge here (pdal, python-pdal), everything else from pip.
name: jointmap
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python =3.11
  - pip
  - pdal =2.8.4
  - python-pdal =3.5.5
  - pip:
      - torch==2.13.0
      - numpy==2.4.6
      - scipy==1.17.1
      - pandas==3.1.2
      - pyarrow==26.0.1
      - laspy==2.7.0
      - lazrs==0.8.2
      - pye57==0.4.19
      - open3d==0.20.0
      - kiss-icp==1.3.0
      - pycolmap==4.2.1
      - scikit-learn==1.9.1
      - matplotlib==3.11.2
      - mplstereonet==0.6.3
      - snakemake==9.27.1
      - snakemake-executor-plugin-slurm==2.8.0
      - jsonschema==4.26.0
      - pyyaml==6.0.4
      - pyproj==3.7.2
      - numba==0.68.1
      - pillow==13.0.0
      - pycocotools==2.0.11
      - pytest==9.2.0
      - ruff==0.17.7
      - snakefmt==2.1.0
      # jointmap itself, from the repository root (conda resolves this next to this file)
      - -e ..
