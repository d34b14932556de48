"""File I/O: images, normal maps, masks, coefficient files, environment maps, meshes, datasets.

One private module per format or concern, their public names re-exported here:

==================  ==========================================================================
module              holds
==================  ==========================================================================
``_images``         :func:`read_image`, :func:`read_image_with_info`, :class:`ImageInfo`,
                    :func:`read_normal_map`, :func:`write_image`, :func:`write_preview`: the
                    generic readers and writers, dispatching on the file's kind
``_exr``            OpenEXR (OpenEXR's ``File`` API): :func:`write_exr`
``_hdr``            Radiance RGBE: :func:`write_hdr`
``_pfm``            PFM: :func:`write_pfm`
``_raster``         8/16-bit PNG, JPEG, TIFF through OpenCV: :func:`write_png`
``_coefficients``   the coefficient-file format: :func:`read_coefficients`,
                    :func:`read_lights`, :func:`read_higher_order`, :func:`read_exposure`,
                    :func:`write_coefficients`, :func:`coefficients_document`
``_dataset``        a fit's inputs from files: :func:`read_fit_inputs`, :class:`FitInputs`, ...
``_stream``         the same files as a stream of fit chunks, one image at a time: :class:`ImageStream`, :class:`NpyMaps`, :func:`prefetched` (read-ahead thread)
``_envmap``         :func:`read_envmap` (an image file plus its map format)
``_mesh``           :func:`load_mesh`, :func:`write_mesh` (trimesh)
``_cameras``        :func:`read_cameras`, :func:`write_cameras`: camera files told apart by
                    content (``_colmap``: COLMAP sparse models, text and binary;
                    ``_transforms``: NeRF / instant-ngp / nerfstudio ``transforms.json``;
                    ``_opencv_calibration``: OpenCV ``FileStorage`` YAML/XML, JSON, npz)
``_depth``          :func:`read_depth_map` (``.npy`` or EXR z-depth)
``_figures``        labelled pictures (titles, colour bars; matplotlib):
                    :func:`write_labelled_panels`, :func:`write_signed_panels` (and
                    the figures themselves)
``_files``          shared helpers: :func:`atomic_write`, :func:`load_npy`,
                    :func:`check_readable`, :func:`write_npy`
``_limits``         the size limits every reader checks against a header before decoding:
                    :func:`size_limits`, :func:`check_image_size`, :func:`check_npy_file`
==================  ==========================================================================

Colour maths (the sRGB transfer function, tone mapping) is :mod:`invlight.color`. This layer
sits above the forward model (``sh``, ``irradiance``, ``frames``, ``convert``, ``envmap``,
``prefiltering``, ``color``, ``cameras``) and below the scene (rendering, capture) and the fit
(docs/architecture.md). The public names are listed once, in ``__init__.pyi``, and each loads
with its module on first use; OpenCV, OpenEXR and trimesh are imported only when a file of
theirs is read or written.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
