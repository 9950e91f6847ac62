"""ROS-free learning core of delfly_ssl_learner: textons, histograms, labels, learners,
evaluation, model files, near-collision detection and the online learner the nodes wrap."""

from .avoidance import AvoidanceConfig, AvoidanceController
from .errors import (
    ConfigurationError,
    CoreError,
    DictionaryError,
    DictionaryMismatchError,
    ImageError,
    LearnerError,
    ModelFileError,
)
from .evaluation import (
    LowPassFilter,
    SlidingCorrelation,
    correlation_over_time,
    evaluate_held_out,
    pearson,
)
from .heading import HeadingChangeDetector
from .histogram import HistogramExtractor, RegionSpec, default_regions, image_from_buffer
from .labels import LabelledBatch, RetrogradeLabeller
from .learners import (
    LEARNER_KINDS,
    ClusteredStore,
    Estimate,
    KnnClusteredLearner,
    KnnFifoLearner,
    KnnLearner,
    Learner,
    WidrowHoffLearner,
    make_learner,
)
from .model_file import ModelContents, confined_model_path, load_model, save_model
from .offline import OfflineRun, run_sequence
from .online import FrameEstimates, OnlineConfig, OnlineSelfSupervisedLearner
from .pipeline import Outcome, Pipeline
from .proximity import NearCollisionDetector, NearCollisionEvent
from .refusal import Refusal
from .textons import TextonDictionary, learn_dictionary, load_dictionary, save_dictionary

__all__ = [
    'AvoidanceConfig',
    'AvoidanceController',
    'HeadingChangeDetector',
    'LEARNER_KINDS',
    'ClusteredStore',
    'ConfigurationError',
    'CoreError',
    'DictionaryError',
    'DictionaryMismatchError',
    'Estimate',
    'FrameEstimates',
    'HistogramExtractor',
    'ImageError',
    'KnnClusteredLearner',
    'KnnFifoLearner',
    'KnnLearner',
    'LabelledBatch',
    'Learner',
    'LearnerError',
    'LowPassFilter',
    'ModelContents',
    'ModelFileError',
    'NearCollisionDetector',
    'NearCollisionEvent',
    'OfflineRun',
    'OnlineConfig',
    'OnlineSelfSupervisedLearner',
    'Outcome',
    'Pipeline',
    'Refusal',
    'RegionSpec',
    'RetrogradeLabeller',
    'SlidingCorrelation',
    'TextonDictionary',
    'WidrowHoffLearner',
    'confined_model_path',
    'correlation_over_time',
    'default_regions',
    'evaluate_held_out',
    'image_from_buffer',
    'learn_dictionary',
    'load_dictionary',
    'load_model',
    'make_learner',
    'pearson',
    'run_sequence',
    'save_dictionary',
    'save_model',
]
