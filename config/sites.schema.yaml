$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row of the site table (config/sites.tsv); empty optional cells are allowed
type: object
additionalProperties: false
properties:
  site:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
    description: site name (letters, digits, '_', '.', '-'; no '/' or spaces; at most 64 chars)
  cloud:
    type: string
    minLength: 1
    description: TLS point cloud (any format PDAL reads, LAS/LAZ/E57/PLY/text)
  images:
    type: string
    description: folder of UAV photographs, or empty
  poses:
    type: string
    description: CSV image,x,y,z of approximate camera centres in the cloud CRS, or empty
  labels:
    type: string
    description: folder of YOLO .txt boxes named like the images, or empty
  truth:
    type: string
    description: folder with synthetic ground truth, or empty
  slope_dip_direction:
    type: number
    minimum: 0
    exclusiveMaximum: 360
    description: slope face dip direction (deg clockwise from North)
  slope_dip:
    type: number
    minimum: 0
    maximum: 90
    description: slope face dip (deg)
  friction_angle:
    type: number
    exclusiveMinimum: 0
    exclusiveMaximum: 90
    description: joint friction angle for kinematic checks (deg)
required: [site, cloud, slope_dip_direction, slope_dip, friction_angle]
