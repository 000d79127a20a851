"""Monocular depth: the depth the paper's "+ Depth" rows read, estimated from the single RGB image.

The paper (section 5, "To analyze the effect of depth") adds "the depth image as another channel in the
input layer of the image tower", estimated with Eigen et al.'s method from the single image. This package
is that estimator, trained on the dataset's own training images, and the input source that feeds its
predictions to the ``_depth`` models:

* ``loss.py``: the scale-invariant log-depth loss of Eigen et al. (2014), valid pixels only;
* ``metrics.py``: the standard depth metrics (abs rel, sq rel, RMSE, RMSE log, delta < 1.25^k), numpy only;
* ``model.py``: :class:`DepthNet`, a torchvision ResNet-18 encoder with a light upsampling decoder;
* ``config.py``: :class:`DepthConfig` and its profiles (``quick``, ``paper``);
* ``train.py``: ``forscene-bench depth train``: the Lightning recipe, the MLflow run, the weights-only
  checkpoint;
* ``predicted.py``: which depth run a CNN-RNN run reads (``depth_model``), the predicted-depth cache
  beside the input cache (uint16 mm, the same size and scale as the sensor depth it replaces), and the same
  prediction for one query image (``forscene-bench predict``).

Heavy backends (torch, Lightning, MLflow) are imported inside the modules that use them; importing this
package imports nothing.
"""
